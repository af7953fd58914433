"""The flags evaluated in the compiled loop equal the numpy reference (persist) on the same
estimates, sample for sample, and carry across chunks."""

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.fdi.residuals import persist
from runtime.io.scenario import parse_scenario
from runtime.studies.study import fault_records
from runtime.engine.truth import Truth


@pytest.fixture(scope="module")
def data():
    bank = Bank("eha")
    truth = Truth(bank.manifest["truth"])
    sc = parse_scenario({"name": "f", "duration_s": 0.3, "seed": 9, "fault": [
        {"target": "lvdt", "mode": "zero", "start_s": 0.1},
        {"target": "bulk_modulus", "mode": "step", "start_s": 0.2, "scale": 0.3}]}, "f")
    sf, sched = fault_records(sc, truth, bank)
    rec, _ = truth.run(truth.start(np.random.SeedSequence(9)), 30001, (0.5, 0.5, 18.0), sf, sched)
    return bank, rec[:, 2:3], rec[:, 0:2]


def test_compiled_flags_equal_the_reference(data):
    bank, u, y = data
    fs = dict(bank.flag_settings(), n_on=37, n_off=11, warmup=2000)
    run = bank.run(u, y, keep_P=False, flags=fs)
    nominal = np.array([s["nominal"] for s in bank.manifest["states"] if s["kind"] == "parameter"])
    r = run.x[:, :, 3:] / nominal - 1                              # (n, n_est, n_par)
    raw = np.abs(r) > fs["thresholds"]
    raw[: fs["warmup"]] = False
    raw[0] = False                                                 # sample 0 only initialises
    assert run.flags.any() and not run.flags.all()
    for e in range(3):
        for p in range(2):
            ref = persist(raw[:, e, p], fs["n_on"], fs["n_off"])
            np.testing.assert_array_equal(run.flags[:, e, p], ref, err_msg=f"E{e + 1} p{p}")


def test_compiled_flags_carry_across_chunks_and_decimate(data):
    bank, u, y = data
    fs = bank.flag_settings()
    whole = bank.run(u, y, keep_P=False, flags=fs)
    st = bank.initial_state()
    a = bank.run(u[:12345], y[:12345], state=st, keep_P=False, flags=fs)
    b = bank.run(u[12345:], y[12345:], state=st, keep_P=False, flags=fs)
    np.testing.assert_array_equal(np.concatenate([a.flags, b.flags]), whole.flags)
    dec = bank.run(u, y, keep_P=False, flags=fs, decimate=10)
    np.testing.assert_array_equal(dec.flags, whole.flags[::10])


def test_thresholds_per_estimator_and_flags_switched_off(data):
    """One threshold per estimator and parameter (``inf``: that flag never rises), each flag
    against its own threshold, as the numpy reference."""
    bank, u, y = data
    thr = np.array([[0.2, 0.35], [0.15, 0.5], [np.inf, 0.25]])          # (n_est, n_par)
    fs = dict(bank.flag_settings(), thresholds=thr, n_on=37, n_off=11, warmup=2000)
    run = bank.run(u, y, keep_P=False, flags=fs)
    nominal = np.array([s["nominal"] for s in bank.manifest["states"] if s["kind"] == "parameter"])
    raw = np.abs(run.x[:, :, 3:] / nominal - 1) > thr
    raw[: fs["warmup"]] = False
    raw[0] = False
    assert not run.flags[:, 2, 0].any() and run.flags[:, :2].any()
    for e in range(3):
        for p in range(2):
            np.testing.assert_array_equal(run.flags[:, e, p],
                                          persist(raw[:, e, p], fs["n_on"], fs["n_off"]),
                                          err_msg=f"E{e + 1} p{p}")


@pytest.mark.parametrize("model", ["eha", "eha_f32"])
def test_the_flags_never_change_the_filter(data, model):
    """The estimates are the same without flags, with the shipped thresholds and with flags
    switched off -- in double and in float (where the float build's tuning is a converted copy
    that must stay alive through the call: a dangling copy once let a later allocation, the
    thresholds, overwrite E3's measurement noise)."""
    _, u, y = data
    bank = Bank(model)
    plain = bank.run(u, y, keep_P=False).x
    for thr in (bank.flag_settings()["thresholds"], np.full((3, 2), np.inf),
                np.array([[0.2, 0.35], [0.2, 0.5], [0.2, np.inf]])):
        got = bank.run(u, y, keep_P=False, flags=dict(bank.flag_settings(), thresholds=thr)).x
        np.testing.assert_array_equal(got, plain)
