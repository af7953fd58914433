"""The unit's healthy baseline: ``calibrate --fit <nominal>`` fits an augmented parameter's
nominal inside ``AugmentedParameter.healthy`` with the same honest interval as every constant,
refuses one outside it, and ``--constants`` makes it the bank's nominal -- on ``eha`` (a
model-structure plant, so the interval can be checked against the truth) and end to end on the
EMA of ``examples/models/ema.py`` (R +10 %, b +30 %)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modelgen.analysis.calibration import CalibrationRefused, Data, calibrate
from modelgen.errors import ModelSpecError
from modelgen.models import get_model
from modelgen.variant import with_constants

from tests.calibration.test_coverage import CHEAP, plant_run

REPO = Path(__file__).resolve().parents[2]
EMA = REPO / "examples/models/ema.py"
FIT = ["A", "C1g", "Ksd_nom", "beta_nom"]       # beta_nom and Vo: only beta / Vo is seen


def _recording(change: dict, seed: int = 3, duration: float = 0.2) -> tuple[Data, dict]:
    spec, T, ic, p, clean = plant_run(change, duration)
    n = len(ic)
    noise = [m.noise_std for m in spec.measurements]
    rng = np.random.default_rng(seed)
    y = clean + rng.standard_normal(clean.shape) * noise
    u = (ic + rng.standard_normal(n) * spec.inputs[0].noise_std)[:, None]
    return Data(f"seed{seed}", np.arange(n) * T, u, y), p


def test_eha_baseline_recovered_within_its_interval():
    data, p = _recording({"Ksd_nom": 1.2, "beta_nom": 0.85, "A": 0.985, "C1g": 0.95})
    res = calibrate(get_model("eha"), [data], fit=FIT, options=CHEAP)
    assert set(res.fitted) == set(FIT)
    for name in ("Ksd_nom", "beta_nom"):
        f = res.fitted[name]
        lo, hi = f["interval95"]
        assert lo <= p[name] <= hi, (name, f, p[name])
        assert f["bounds"] == list(get_model("eha").baseline_bounds()[name])
        assert f["std"] >= 0.999 * f["std_gauss_newton"] > 0     # never below its Fisher std
    assert res.fitted["Ksd_nom"]["change_rel"] == pytest.approx(0.2, abs=0.01)
    assert res.fitted["beta_nom"]["change_rel"] == pytest.approx(-0.15, abs=0.01)


def test_eha_baseline_outside_the_healthy_range_is_refused():
    data, _ = _recording({"Ksd_nom": 2.25})          # the flex-seal fault of Table 2
    with pytest.raises(CalibrationRefused) as exc:
        calibrate(get_model("eha"), [data], fit=FIT, options=CHEAP)
    text = str(exc.value)
    assert "Ksd_nom" in text and "healthy baseline of Ksd" in text
    assert "the unit may already be faulty" in text and "\n" not in text


def test_healthy_range_is_declared_checked_and_enforced_by_constants():
    spec = get_model("eha")
    ksd = spec.constant("Ksd_nom").value
    assert spec.baseline_bounds()["Ksd_nom"] == pytest.approx((0.5 * ksd, 1.5 * ksd))
    assert with_constants(spec, {"Ksd_nom": 1.2 * ksd}).constant("Ksd_nom").value == 1.2 * ksd
    with pytest.raises(ModelSpecError, match="may already be faulty"):
        with_constants(spec, {"Ksd_nom": 2.25 * ksd})
    bad = dataclasses.replace(spec.parameters[0], healthy=(1.2, 2.0))
    with pytest.raises(ModelSpecError, match=r"parameters.Ksd.healthy: expected lo < 1 < hi"):
        dataclasses.replace(spec, parameters=(bad,) + spec.parameters[1:])


def _cli(args, env):
    return subprocess.run([sys.executable, "-m", "runtime", *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=600)


SCENARIO = """name = "{name}"
duration_s = 2.0
seed = {seed}
model = "ema"
[command]
offset_deg = {off}
amplitude_deg = {amp}
omega_rad_s = {omega}
[plant]
R_nom = {{ rel = 0.10 }}
b_nom = {{ rel = 0.30 }}
"""
WINDING = """[[fault]]
target = "winding"
mode = "step"
start_s = 1.0
scale = 1.6
"""


@pytest.mark.codegen
def test_ema_unit_calibrated_then_diagnosed(tmp_path):
    env = dict(os.environ, EHAFDD_GENERATED_DIR=str(tmp_path / "gen"))
    r = _cli(["generate", "--model", EMA, "--out", tmp_path / "gen"], env)
    assert r.returncode == 0, r.stderr
    files = {"cal": SCENARIO.format(name="cal", seed=21, off=3.0, amp=15.0, omega=8.0),
             "healthy": SCENARIO.format(name="healthy", seed=5, off=5.0, amp=20.0, omega=6.0)}
    files["winding"] = files["healthy"].replace('"healthy"', '"winding"') + WINDING
    for k, text in files.items():
        (tmp_path / f"{k}.toml").write_text(text)
    r = _cli(["study", tmp_path / "cal.toml", "--out", tmp_path / "rec", "--no-figures"], env)
    assert r.returncode == 0, r.stderr
    rec = tmp_path / "rec" / "recording.csv"
    # the constants alone cannot explain this unit: rejected, blaming a fault
    r = _cli(["calibrate", rec, "--model", EMA, "--out", tmp_path / "c0", "--no-figures"], env)
    assert "NOT accepted" in r.stderr
    # with the healthy baselines of R and b
    r = _cli(["calibrate", rec, "--model", EMA, "--fit", "k_s,R_nom,b_nom",
              "--out", tmp_path / "cal", "--no-figures"], env)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "cal" / "report.json").read_text())
    fitted = rep["fitted"]
    assert fitted["R_nom"]["change_rel"] == pytest.approx(0.10, abs=0.01)
    assert fitted["b_nom"]["change_rel"] == pytest.approx(0.30, abs=0.01)
    assert fitted["k_s"]["change_rel"] == pytest.approx(0.0, abs=0.01)
    for k, want in (("healthy", "none"), ("winding", "winding")):
        r = _cli(["study", tmp_path / f"{k}.toml", "--model", EMA, "--constants",
                  tmp_path / "cal" / "constants.toml", "--out", tmp_path / k, "--no-figures"],
                 env)
        assert r.returncode == 0, r.stderr
        res = json.loads((tmp_path / k / "result.json").read_text())
        assert res["diagnosis"] == want, res["signature"]
    # a unit whose R is 1.7 x the datasheet's: refused, one line, exit 2
    (tmp_path / "bad.toml").write_text(files["cal"].replace("rel = 0.10", "rel = 0.70"))
    r = _cli(["study", tmp_path / "bad.toml", "--out", tmp_path / "bad", "--no-figures"], env)
    r = _cli(["calibrate", tmp_path / "bad" / "recording.csv", "--model", EMA, "--fit",
              "k_s,R_nom,b_nom", "--out", tmp_path / "badc", "--no-figures"], env)
    assert r.returncode == 2 and "may already be faulty" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
