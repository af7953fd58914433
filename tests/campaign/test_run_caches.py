"""What a campaign worker keeps between runs, against fresh derivations: the bank's values
derived from its configuration (thresholds, D-matrices, flag settings, the isolation memos) are
made once per configuration object, so two banks with different configurations in one process,
and a bank given a new configuration, each get their own; and the cheaper forms of per-run work
(the scaling to SI in blocks, flags read in column order without a transposed copy, settling on
row codes, dropouts counted per block) give the same bytes as the forms they replace."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.fdi.compiled import gate_flags
from runtime.fdi.detectors import evaluate_run, settle, settle_coded
from runtime.fdi.diagnosis import dmatrix_from_manifest, extended_dmatrix, isolate, restrict
from runtime.fdi.health import DropoutTracker
from runtime.fdi import residuals as R
from runtime.io.config import load_config, parse_config
from runtime.io.detector_config import parse_detectors
from runtime.io.scenario import parse_scenario
from runtime.studies.evaluation import _column_order
from runtime.studies.simulate import fault_records, simulate

# E3 raises no flex-seal flag: its D-matrix, its thresholds and its verdicts differ
E3_KSD_OFF = {"residuals": {"threshold": {"Ksd": {"E1": 0.2, "E2": 0.2, "E3": math.inf},
                                          "beta": 0.35}}}


def _configs(manifest):
    return {"declared": load_config(manifest),
            "E3 Ksd off": parse_config(E3_KSD_OFF, manifest, "E3 Ksd off")}


def _fresh(bank: Bank, cfg) -> dict:
    """The derived values computed from scratch for ``cfg``."""
    names = [s["name"] for s in bank.manifest["states"] if s["kind"] == "parameter"]
    thr = cfg.residuals.threshold_matrix(names, bank.names)
    active = np.isfinite(thr).reshape(-1)
    return {"thr": thr, "dm": restrict(dmatrix_from_manifest(bank.manifest), active),
            "xdm": extended_dmatrix(bank.manifest, active)}


def test_two_banks_and_a_new_configuration_get_their_own_derived_values():
    probe = Bank("eha")
    cfgs = _configs(probe.manifest)
    banks = {k: Bank("eha", c) for k, c in cfgs.items()}
    for _ in range(2):                                  # interleaved, with warm caches
        for k, bank in banks.items():
            want = _fresh(bank, cfgs[k])
            np.testing.assert_array_equal(bank.threshold_matrix(), want["thr"])
            np.testing.assert_array_equal(bank.dmatrix().matrix, want["dm"].matrix)
            assert (bank.dmatrix().active is None) == (want["dm"].active is None)
            np.testing.assert_array_equal(bank.extended_dmatrix().matrix, want["xdm"].matrix)
            np.testing.assert_array_equal(bank.extended_dmatrix().active, want["xdm"].active)
    assert banks["declared"].dmatrix().active is None
    assert not banks["E3 Ksd off"].dmatrix().active[2]           # FS3
    assert banks["declared"].flag_settings() is not None
    off = banks["E3 Ksd off"].flag_settings()["thresholds"]       # (n_est, n_par)
    assert off[2, 0] == np.inf and np.isfinite(np.delete(off.ravel(), 4)).all()
    # a bank handed another configuration derives from it, not from its cache
    bank = banks["declared"]
    bank.dmatrix()
    bank.config = cfgs["E3 Ksd off"]
    assert not bank.dmatrix().active[2]
    assert bank.flag_settings()["thresholds"][2, 0] == np.inf
    bank.config = cfgs["declared"]
    assert bank.dmatrix().active is None
    # what the cache hands out cannot be changed in place
    with pytest.raises(ValueError):
        bank.threshold_matrix()[0, 0] = 1.0
    fs = bank.flag_settings()
    fs["n_on"] = 0                                      # a copy: the cache keeps its own
    assert bank.flag_settings()["n_on"] >= 1
    with pytest.raises(ValueError):
        fs["thresholds"][0] = 1.0


def _verdict(bank, truth, det, sc) -> dict:
    data = simulate(sc, bank, truth)
    out = evaluate_run(data, bank, det, sc.fault_start_s)
    ev = data.evaluation
    out["paper"] = (ev.diagnosis, ev.settled_at, ev.first_alarm, ev.timeline, ev.sequence,
                    ev.signature.tolist())
    return out


def test_runs_through_two_banks_in_one_process_match_fresh_banks():
    """The same runs through two banks with different configurations, interleaved in one
    process (memos filled by the other bank's runs), equal those of banks made for each."""
    truth = Truth("eha_truth")
    cfgs = _configs(Bank("eha").manifest)
    scs = [parse_scenario({"name": n, "duration_s": 0.35, "seed": 70 + i,
                           "command": {"offset_deg": 0.5, "amplitude_deg": 0.45,
                                       "omega_rad_s": 17.0}, "fault": f}, n)
           for i, (n, f) in enumerate([
               ("lvdt-zero", [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]),
               ("flex-seal", [{"target": "flex_seal", "mode": "step", "scale": 2.25,
                               "start_s": 0.15}])])]
    shared = {k: Bank("eha", c) for k, c in cfgs.items()}
    got = {}
    for sc in scs:
        for k, bank in shared.items():
            det = parse_detectors(None, bank.manifest, bank.config.residuals)
            got[k, sc.name] = _verdict(bank, truth, det, sc)
    for (k, name), v in got.items():
        bank = Bank("eha", cfgs[k])                     # nothing cached yet
        det = parse_detectors(None, bank.manifest, bank.config.residuals)
        assert v == _verdict(bank, truth, det, next(s for s in scs if s.name == name)), (k, name)
    # the configurations do differ on these runs (else the test could not fail)
    assert any(got["declared", n] != got["E3 Ksd off", n] for n in ("lvdt-zero", "flex-seal"))


def test_flags_read_in_column_order_equal_the_transposed_copy():
    rng = np.random.default_rng(6)
    n_t, n_e, n_p = 400, 3, 2
    f3 = rng.random((n_t, n_e, n_p)) < 0.3
    valid = rng.random((n_t, n_e)) < 0.9
    en = rng.random(n_t) < 0.8
    est_of = np.tile(np.arange(n_e), n_p)
    src = np.arange(n_e * n_p).reshape(n_e, n_p).T.reshape(-1)
    want = gate_flags(_column_order(f3), est_of, valid, en)
    got = gate_flags(f3.reshape(n_t, -1), est_of, valid, en, src)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="src"):
        gate_flags(f3.reshape(n_t, -1), src=np.array([0, 6]))


@pytest.fixture(scope="module")
def bank_run():
    """A pressure-transducer failure run through the bank with the compiled flags."""
    bank, truth = Bank("eha"), Truth("eha_truth")
    sc = parse_scenario({"name": "p", "duration_s": 0.3, "seed": 3, "fault": [
        {"target": "pressure", "mode": "zero", "start_s": 0.15}]}, "p")
    cmd = (sc.command.offset_deg, sc.command.amplitude_deg, sc.command.omega_rad_s)
    sensor_faults, schedules = fault_records(sc, truth, bank)
    rec, _ = truth.run(truth.start(np.random.SeedSequence(sc.seed)),
                       int(round(sc.duration_s / bank.T)) + 1, cmd, sensor_faults, schedules)
    run = bank.run(truth.signals(bank.input_names, rec, 0, cmd),
                   truth.signals(bank.measurement_names, rec, 0, cmd),
                   flags=bank.flag_settings(), keep_P=False)
    return bank, run


def test_evaluate_takes_the_compiled_layout(bank_run):
    bank, run = bank_run
    idx = [i for i, s in enumerate(bank.manifest["states"]) if s["kind"] == "parameter"]
    rc = bank.config.residuals
    t = run.k * bank.T
    valid = np.ones((len(t), len(bank.names)), dtype=bool)
    valid[-500:, 2] = False                             # an estimator invalid at the end
    args = (bank.dmatrix(), t, run.x[:, :, idx],
            np.array([bank.manifest["states"][i]["nominal"] for i in idx]),
            bank.threshold_matrix(), valid, rc.persistence_s, rc.clear_s, rc.settle_s, bank.T,
            rc.warmup_s, None)
    want = R.evaluate(*args, _column_order(run.flags), compiled=False)
    assert want.diagnosis == "pressure" and len(want.timeline) > 1
    memo: dict = {}
    for compiled in (True, False, True):                # the memo shared between calls
        got = R.evaluate(*args, run.flags, compiled=compiled, memo=memo)
        for f in dataclasses.fields(want):
            if f.name != "inputs":
                a, b = getattr(got, f.name), getattr(want, f.name)
                assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name


def test_settling_on_codes_equals_settling_on_rows():
    dm = dmatrix_from_manifest(Bank("eha").manifest)
    rng = np.random.default_rng(8)
    t = np.arange(3000) * 1e-4
    memo_rows: dict = {}
    memo_codes: dict = {}
    for trial in range(6):
        # long stretches, so that candidates settle
        base = rng.random((30, 6)) < 0.4
        flags = np.repeat(base, 100, axis=0)
        flags ^= rng.random(flags.shape) < 0.002
        iso = (lambda row: isolate(dm, row))
        want = settle(t, flags, iso, 20, invalid=trial == 3)
        _, code = gate_flags(flags)
        assert settle_coded(t, code, 6, iso, 20, trial == 3, memo_codes) == want
        assert settle(t, flags, iso, 20, trial == 3, compiled=True, memo=memo_codes) == want
        assert settle(t, flags, iso, 20, trial == 3, memo=memo_rows) == want


def test_dropouts_counted_per_block_equal_the_joined_chunk():
    rng = np.random.default_rng(9)
    a, b = DropoutTracker(["u", "x", "p"], 1e-5), DropoutTracker(["u", "x", "p"], 1e-5)
    for chunk in range(5):
        y = rng.normal(size=(200, 3))
        if chunk in (1, 2):
            y[150:, 1] = np.nan                      # a gap across the chunks' edge
            y[:30, 1] = np.nan
        if chunk == 3:
            y[rng.random(200) < 0.1, 2] = np.nan
            y[7, 0] = np.inf                         # not a missing sample
        a.update(y)
        b.update(y[:, :1], y[:, 1:])
    assert a.report(1e-4) == b.report(1e-4)
    for f in ("run", "run_start", "longest", "longest_start", "missing"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.k == b.k == 1000


@pytest.mark.parametrize("duration_s", [0.2, 1.3])
def test_stage_cpu_times_are_part_of_the_runs_cpu(duration_s):
    """``StudyData.stage_cpu_s``: the CPU of the compiled truth and bank loops, each taken on the
    thread that ran it -- in one call (0.2 s) and pipelined with the truth on a second thread
    (1.3 s, several chunks): both positive and together within the process's CPU of the run."""
    import time

    from runtime.studies.study import CHUNK
    bank = Bank("eha")
    truth = Truth(bank.manifest["truth"])
    sc = parse_scenario({"name": "t", "duration_s": duration_s, "seed": 3, "model": "eha"}, "t")
    c0 = time.process_time()
    data = simulate(sc, bank, truth)
    cpu = time.process_time() - c0
    st = data.stage_cpu_s
    assert (data.n_samples > CHUNK) == (duration_s > 1.0)
    assert sorted(st) == ["bank", "truth"] and st["truth"] > 0 and st["bank"] > 0
    assert st["truth"] + st["bank"] <= cpu + 0.01
