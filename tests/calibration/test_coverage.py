"""Coverage of the 95 % intervals on a plant whose structure is the model's (constants changed).

The plant is an independent numpy RK4 simulation (10 us) of the estimator's own equations
(lumped chamber, square-root orifice factor, two-chamber stiffening, first-order valve, smoothed
Coulomb friction) with every calibratable constant moved off nominal, driven by a closed-loop
coil current recorded from the project's truth; the recorded current carries the current
sensor's noise and x, pm the LVDT's and the pressure transducer's.  Twenty noise seeds,
0.2 s recordings (cheap).
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.engine.truth import Truth

from modelgen.analysis.calibration import Data, Options, calibrate
from modelgen.models import get_model

CHANGE = dict(A=0.985, Vo=1.05, m=0.96, beq=1.2, C1g=0.95, C2g=0.75, wv=0.8)
SEEDS = 20
DURATION = 0.2
CHEAP = Options(grid_s=2e-4, node_s=2e-3)   # decimated: half the cost


def plant_run(change: dict, duration: float, **values: float):
    """The noise-free model-structure run both calibration tests fit: ``(spec, T, ic, p,
    clean)`` -- eha, the truth's period, the coil current recorded from the truth's closed loop
    (command 0.3 + 1.0 sin 25 t deg, no noise), the plant's constants (eha's, times ``change``,
    then ``values`` set) and its (n, 2) x, Pm."""
    spec = get_model("eha")
    truth = Truth("eha_truth")
    n = int(round(duration / truth.T)) + 1
    rec, _ = truth.run(truth.start(np.random.SeedSequence(11)), n, (0.3, 1.0, 25.0),
                       noise_std=np.zeros(len(truth.columns)), keep_truth=False)
    ic = rec[:, truth.columns.index("i_c")]
    p = {c.name: c.value for c in spec.constants}
    p.update({k: p[k] * v for k, v in change.items()})
    p.update(values)
    return spec, truth.T, ic, p, _plant(ic, truth.T, p)


def _plant(ic: np.ndarray, T: float, p: dict) -> np.ndarray:
    """(n, 2) noise-free x, Pm of the model-structure plant (vectorised over nothing: one
    input for every seed, the seeds differ in the noise)."""
    def f(s, i):
        x, v, Pm, iv = s
        stiff = 1 / np.maximum(1 - (2 * p["A"] * x / p["Vo"]) ** 2, 0.05)
        q = p["C1g"] * iv * np.sqrt(max(1 - np.sign(iv) * Pm / p["Ps"], 1e-6))
        fric = p["Fc"] * v / np.sqrt(v * v + p["v_coulomb"] ** 2)
        return np.array([v, (-p["Ksd_nom"] / p["lT"] ** 2 * x - p["beq"] * v - fric
                             + p["A"] * Pm) / p["m"],
                         4 * p["beta_nom"] / p["Vo"] * stiff * (q - p["A"] * v - p["C2g"] * Pm),
                         p["wv"] * (i - iv)])
    s = np.zeros(4)
    out = np.empty((len(ic), 2))
    for k, i in enumerate(ic):
        out[k] = s[0], s[2]
        k1 = f(s, i)
        k2 = f(s + T / 2 * k1, i)
        k3 = f(s + T / 2 * k2, i)
        k4 = f(s + T * k3, i)
        s = s + T / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


@pytest.mark.slow
def test_intervals_cover_the_true_constants():
    spec, T, ic, p, clean = plant_run(CHANGE, DURATION, Fc=300.0)
    n = len(ic)
    noise = {m.name: m.noise_std for m in spec.measurements}
    t = np.arange(n) * T
    hits: dict[str, int] = {}
    for seed in range(SEEDS):
        rng = np.random.default_rng(seed)
        y = clean + rng.standard_normal(clean.shape) * [noise["x"], noise["pm"]]
        u = (ic + rng.standard_normal(n) * spec.inputs[0].noise_std)[:, None]
        res = calibrate(spec, [Data(f"seed{seed}", t, u, y)], options=CHEAP)
        assert set(res.fitted) == set(CHANGE) | {"Fc"}
        for name, f in res.fitted.items():
            lo, hi = f["interval95"]
            hits[name] = hits.get(name, 0) + int(lo <= p[name] <= hi)
    # issue #13: at least 18 of 20 for every fitted constant (measured: 19 or 20 of 20)
    assert min(hits.values()) >= 18, hits
