"""float32 for embedded targets: the single-precision builds (``<model>_f32``) against the double
ones on the same data, and their covariance over 10^7 updates.

Bound on the estimates: the float build rounds every operation to 2^-24 ~ 6e-8 of O(1) scaled
quantities; the filter is stable, so the rounding does not grow without bound but is integrated
over the parameters' memory (their random walk forgets within milliseconds: hundreds to
thousands of steps) and weighted by how weakly each parameter is observed.  Measured (the paper's five cases and a
current failure): at most 2.5e-3 of nominal, medians 1e-5 to 5e-5, settling within one sample.  The bound, 5e-3 of nominal, is a fortieth of the tightest
residual threshold (0.2) and half the filters' own noise-driven spread (about 1 %): rounding can
neither raise nor clear a flag except within a few samples of a threshold crossing -- hence the
same diagnosis and the same isolation time within a few samples.
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.engine.bank import precision_model
from runtime.io.scenario import parse_scenario
from runtime.studies.paper import paper_cases
from runtime.studies.study import simulate

PAPER_CASES = paper_cases()          # examples/paper/, the paper's five cases
CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}
BOUND = 5e-3            # |theta_float - theta_double| / nominal
SAMPLES = 5             # isolation (settling) times agree within this many samples
CASES = {c["name"]: c for c in PAPER_CASES if c["name"] in ("fault-free", "lvdt-failure",
                                                           "bulk-modulus-fault")}
CASES["current-failure"] = {"name": "current-failure", "duration_s": 0.5, "seed": 6,
                            "command": CMD,
                            "fault": [{"target": "current", "mode": "zero", "start_s": 0.3}]}
RUNS = [("eha", c) for c in ("fault-free", "lvdt-failure", "bulk-modulus-fault")] + \
       [("eha_current", c) for c in ("fault-free", "current-failure", "bulk-modulus-fault")]


def test_float_build_loads_as_float32_with_the_double_builds_tuning(banks):
    single, double = banks("eha_current_f32"), banks("eha_current")
    assert single.dtype == np.float32 and single.precision == "float32"
    assert double.dtype == np.float64 and double.precision == "float64"
    assert single.config.source == double.config.source
    for key in ("q", "r", "p0", "z0", "lo", "hi"):
        np.testing.assert_array_equal(getattr(single.config, key), getattr(double.config, key))
    assert single.initial_state().dtype == np.float32
    assert precision_model("eha", "float") == "eha_f32" == precision_model("eha_f32", "float")
    assert precision_model("eha") == "eha"
    with pytest.raises(ValueError, match="state"):
        single.run(np.zeros((2, 1)), np.zeros((2, 3)), state=double.initial_state())


@pytest.mark.parametrize("model, case", RUNS, ids=[f"{m}-{c}" for m, c in RUNS])
def test_double_and_float_builds_agree(banks, truths, model, case):
    double, single = banks(model), banks(model + "_f32")
    truth = truths(double.manifest["truth"])
    sc = parse_scenario({**CASES[case], "model": model}, case)
    d = simulate(sc, double, truth, decimate=1)
    f = simulate(sc, single, truth, decimate=1)
    ed, ef = d.evaluation, f.evaluation
    assert ef.diagnosis == ed.diagnosis
    T = double.T
    for a, b in ((ed.settled_at, ef.settled_at), (ed.first_flag_at, ef.first_flag_at)):
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= SAMPLES * T + 1e-12
    # estimates of every estimator a failed sensor leaves alone
    failed = {x.target for x in sc.faults if x.is_sensor}
    clean = [e for e, est in enumerate(double.manifest["bank"]) if not failed & set(est["sensors"])]
    idx = [i for i, s in enumerate(double.manifest["states"]) if s["kind"] == "parameter"]
    nominal = np.array([double.manifest["states"][i]["nominal"] for i in idx])
    after = d.t >= double.config.residuals.warmup_s
    diff = np.abs(f.estimates[after][:, clean][..., idx] - d.estimates[after][:, clean][..., idx])
    assert np.all(np.isfinite(diff))
    assert np.max(diff / nominal) < BOUND
    states = np.abs((f.estimates[after] - d.estimates[after]) / double.scale)[:, clean][..., :idx[0]]
    assert np.max(states) < BOUND                   # physical states, scaled units (O(1))
    assert list(f.status) == list(d.status)


@pytest.mark.slow
def test_float_covariance_stays_symmetric_positive_definite_over_1e7_updates(banks, truths):
    """10^7 samples through the whole float bank (all three estimators, in C): every step checks
    the estimate is finite and diag(P) > 0, every 1000th sample a float Cholesky of P; the
    stored covariances are exactly symmetric with positive eigenvalues (checked in double).
    The data: the truth from rest for 0.55 s, then its last 20 command periods over and over
    (the periodic steady state: the seam is a 0.7-sample phase step)."""
    bank = banks("eha_current_f32")
    truth = truths(bank.manifest["truth"])
    cmd = (0.5, 0.5, 18.0)
    k_a, n_rep = 55_000, int(round(20 * 2 * np.pi / cmd[2] / bank.T))
    rec, _ = truth.run(truth.start(np.random.SeedSequence(3)), k_a + n_rep, cmd, keep_truth=False)
    u = truth.signals(bank.input_names, rec, 0, cmd).astype(np.float32)
    y = truth.signals(bank.measurement_names, rec, 0, cmd).astype(np.float32)
    state = bank.initial_state()
    done, worst = 0, np.inf
    total = 10_000_000
    while done < total:
        a = 0 if done == 0 else k_a
        m = min(len(u) - a, total - done)
        run = bank.run(u[a:a + m], y[a:a + m], state=state, decimate=1000, keep_P=True)
        done += m
        assert not run.status.any(), (done, run.status, run.diverged_k)
        P = run.P.reshape(-1, bank.dims["n_x"], bank.dims["n_x"])
        assert np.all(P == np.swapaxes(P, -1, -2))
        worst = min(worst, float(np.linalg.eigvalsh(P).min()))
    assert done == total and int(state[0, bank.layout["k"]]) == total
    assert worst > 0
    # and the estimates are still the nominal parameters (the data are fault-free)
    idx = [i for i, s in enumerate(bank.manifest["states"]) if s["kind"] == "parameter"]
    np.testing.assert_allclose(run.z[-1][:, idx], 1.0, atol=0.15)
