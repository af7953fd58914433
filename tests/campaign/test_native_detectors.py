"""The compiled residual tests (runtime/fdi/native/detectors.c) against the numpy reference, on
real runs: a campaign run's whole verdict (every test's diagnosis, alarm and times, every peak)
must be the same bytes whichever computes it, and so must the paper's evaluation (flags gated by
validity and excitation, timeline, settled diagnosis, the faults-in-sequence rule) and the
excitation monitor.  The runs: fault-free, each sensor-fault mode, process steps and ramps, a
dropout, two faults in sequence, and runs with an estimator made invalid part-way (its estimates
NaN from there, as the bank leaves a diverged one), so the masking of invalid columns is
exercised on real histories."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.fdi.compiled import changes, detector_statistics, gate_flags
from runtime.fdi.detectors import evaluate_run
from runtime.fdi.health import ExcitationMonitor, NoiseTracker
from runtime.fdi.residuals import gate_reference
from runtime.io.config import load_config
from runtime.io.detector_config import parse_detectors
from runtime.io.scenario import parse_scenario
from runtime.studies.evaluation import _column_order, evaluate_bank
from runtime.studies.monitors import excitation_monitor
from runtime.studies.simulate import simulate

CMD = {"offset_deg": 0.5, "amplitude_deg": 0.45, "omega_rad_s": 17.0}
RUNS = {
    "fault-free": [],
    "lvdt-zero": [{"target": "lvdt", "mode": "zero", "start_s": 0.2}],
    "lvdt-stuck": [{"target": "lvdt", "mode": "stuck", "start_s": 0.15}],
    "lvdt-drift": [{"target": "lvdt", "mode": "drift", "value": 0.03, "start_s": 0.2}],
    "pressure-bias": [{"target": "pressure", "mode": "bias", "value": 2e6, "start_s": 0.25}],
    "pressure-noise": [{"target": "pressure", "mode": "noise", "value": 1e6, "start_s": 0.2}],
    "pressure-gain": [{"target": "pressure", "mode": "gain", "scale": 0.5, "start_s": 0.2}],
    "pressure-dropout": [{"target": "pressure", "mode": "dropout", "start_s": 0.3,
                          "end_s": 0.33}],
    "flex-seal-step": [{"target": "flex_seal", "mode": "step", "scale": 2.25, "start_s": 0.2}],
    "bulk-modulus-ramp": [{"target": "bulk_modulus", "mode": "ramp", "scale": 0.2,
                           "start_s": 0.15, "end_s": 0.2}],
    "flex-seal-then-pressure": [{"target": "flex_seal", "mode": "step", "scale": 2.25,
                                 "start_s": 0.15},
                                {"target": "pressure", "mode": "zero", "start_s": 0.3}],
}


@pytest.fixture(scope="module")
def setup():
    bank = Bank("eha")
    truth = Truth(bank.manifest["truth"])
    det = parse_detectors(None, bank.manifest, bank.config.residuals)
    return bank, truth, det


@pytest.fixture(scope="module")
def runs(setup):
    bank, truth, _ = setup
    out = {}
    for i, (name, faults) in enumerate(sorted(RUNS.items())):
        sc = parse_scenario({"name": name, "duration_s": 0.5, "seed": 30 + i, "command": CMD,
                             "fault": faults}, name)
        out[name] = (sc, simulate(sc, bank, truth))
    return out


def invalidated(bank, data, e: int, k: int):
    """``data`` with estimator ``e`` diverged at global sample ``k`` (NaN estimates and NIS from
    there, as the compiled bank leaves a diverged estimator), its evaluation redone."""
    est, nis = data.estimates.copy(), data.nis.copy()
    from_k = np.rint(data.t / bank.T).astype(np.int64) >= k
    est[from_k, e] = np.nan
    nis[from_k, e] = np.nan
    status, div = data.status.copy(), data.diverged_k.copy()
    status[e], div[e] = 1, k
    kk = np.rint(data.t / bank.T).astype(np.int64)
    flags = data.evaluation.flags.reshape(len(data.t), -1, len(bank.names)).transpose(0, 2, 1)
    ev = evaluate_bank(bank, data.t, est, status, div, kk, data.decimate * bank.T, None,
                       np.ascontiguousarray(flags))
    return dataclasses.replace(data, estimates=est, nis=nis, status=status, diverged_k=div,
                               evaluation=ev)


def both(data, bank, det, fault_start):
    a = evaluate_run(data, bank, det, fault_start, compiled=True)
    b = evaluate_run(data, bank, det, fault_start, compiled=False)
    return json.dumps(a, sort_keys=True), json.dumps(b, sort_keys=True), a


@pytest.mark.parametrize("name", sorted(RUNS))
def test_campaign_verdict_is_the_same_compiled_and_in_numpy(setup, runs, name):
    bank, _, det = setup
    sc, data = runs[name]
    a, b, rec = both(data, bank, det, sc.fault_start_s)
    assert a == b
    # a real verdict, not an empty one: every test reported, every peak a number
    assert set(rec["tests"]) == {"threshold", "cusum", "glr", "nis", "combined"}
    side = "pre" if sc.fault_start_s is None else "post"       # fault-free: all of it is "pre"
    assert all(v is not None for p in rec["peaks"].values() for v in p[side])


@pytest.mark.parametrize("name,e,k", [("flex-seal-step", 0, 31_000), ("fault-free", 2, 12_345),
                                      ("lvdt-zero", 1, 20_000)])
def test_invalid_estimator_columns_are_masked_alike(setup, runs, name, e, k):
    bank, _, det = setup
    sc, data = runs[name]
    bad = invalidated(bank, data, e, k)
    a, b, rec = both(bad, bank, det, sc.fault_start_s)
    assert a == b
    assert rec["invalid_estimators"] == [bank.names[e]]


def test_statistics_bit_for_bit_with_persistence_and_a_coarser_grid(setup, runs):
    """Persistence and clearing above one grid sample, a grid of 5 samples and a fault start
    inside the run: the peaks and flags of both implementations are equal as floats (including
    -inf) and as booleans."""
    bank, _, _ = setup
    cfg = load_config(bank.manifest)
    det = parse_detectors({"period_s": 5e-5, "cusum": {"persistence_s": 3e-4, "drift": 0.3},
                           "glr": {"persistence_s": 2e-4, "window_s": 0.004},
                           "nis": {"persistence_s": 5e-4, "clear_s": 1e-3}},
                          bank.manifest, cfg.residuals)
    for name in ("bulk-modulus-ramp", "pressure-dropout", "flex-seal-then-pressure"):
        sc, data = runs[name]
        a, b, _ = both(data, bank, det, sc.fault_start_s)
        assert a == b, name


def test_the_compiled_statistics_against_window_min_on_random_data():
    """The van Herk peaks and the pruned GLR on data with ties, spikes and -inf."""
    rng = np.random.default_rng(5)
    n_t, n_e, n_x = 4001, 2, 3
    est = 1.0 + 0.05 * rng.normal(size=(n_t, n_e, n_x))
    est[1000:1400, 0, 2] += 0.3                                   # a shift
    est[::97, 1, 1] = np.nan
    est[2000:2003] = 1.0                                          # exact ties of zero residual
    nis = rng.chisquare(2, size=(n_t, n_e))
    nis[::13] = np.nan
    from runtime.fdi.detectors import _statistics
    from runtime.io.detector_config import TestConfig
    cfg = {t: TestConfig(t, (), np.full(n_e * 2 if t != "nis" else n_e, 0.003), 0.0, 0.0)
           for t in ("cusum", "glr", "nis")}
    for first_invalid in ([n_t, n_t], [n_t, 2500]):
        for d, n_on_thr, glr_w in ((1, 1, 7), (4, 33, 50), (7, 500, 1)):
            n_on = {"cusum": 1, "glr": 3, "nis": 2}
            n_off = {"cusum": 5, "glr": 1, "nis": 9}
            args = (est, nis, [1, 2], np.array([1.0, 1.0]), np.array([0.2, 0.1]))
            tail = (40, 1700, n_on_thr, d, -(-40 // d), -(-1700 // d), 0.5, 1e-4 * d,
                    glr_w, 25)
            pk, fl = detector_statistics(*args, first_invalid, *tail,
                                         {t: c.threshold for t, c in cfg.items()}, n_on, n_off)
            valid = np.arange(n_t)[:, None] < np.array(first_invalid)[None, :]
            rp, rf = _statistics(*args, valid, first_invalid[1] < n_t, *tail, cfg, n_on, n_off)
            for t in pk:
                np.testing.assert_array_equal(pk[t][0], rp[t][0])
                np.testing.assert_array_equal(pk[t][1], rp[t][1])
            for t in fl:
                np.testing.assert_array_equal(fl[t], rf[t])


def test_paper_evaluation_is_the_same_gated_in_c_and_in_numpy(setup, runs):
    """The run's evaluation (flags gated by validity and excitation, timeline, settling, the
    faults-in-sequence rule): compiled gating and the numpy reference agree on every field."""
    bank, _, _ = setup
    for name in ("flex-seal-then-pressure", "pressure-dropout", "lvdt-stuck"):
        _, data = runs[name]
        for bad in (data, invalidated(bank, data, 1, 25_000)):
            k = np.rint(bad.t / bank.T).astype(np.int64)
            flags = np.ascontiguousarray(bad.evaluation.flags.reshape(
                len(bad.t), -1, len(bank.names)).transpose(0, 2, 1))
            enabled = np.ones(len(bad.t), dtype=bool)
            enabled[3000:3500] = False                          # an unexcited stretch
            evs = []
            for compiled in (True, False):
                import runtime.fdi.residuals as R
                from runtime.fdi.diagnosis import dmatrix_from_manifest
                idx = [i for i, s in enumerate(bank.manifest["states"])
                       if s["kind"] == "parameter"]
                states = bank.manifest["states"]
                valid = np.ones((len(k), len(bank.names)), dtype=bool)
                for e, s in enumerate(bad.status):
                    if s:
                        valid[k >= bad.diverged_k[e], e] = False
                rc = bank.config.residuals
                evs.append(R.evaluate(dmatrix_from_manifest(bank.manifest), bad.t,
                                      bad.estimates[:, :, idx],
                                      np.array([states[i]["nominal"] for i in idx]),
                                      np.array([rc.threshold[states[i]["name"]] for i in idx]),
                                      valid, rc.persistence_s, rc.clear_s, rc.settle_s,
                                      bad.decimate * bank.T, rc.warmup_s, enabled,
                                      _column_order(flags), compiled=compiled))
            a, b = evs
            for f in dataclasses.fields(a):
                if f.name == "inputs":
                    continue
                x, y = getattr(a, f.name), getattr(b, f.name)
                if isinstance(x, np.ndarray):
                    np.testing.assert_array_equal(x, y)
                else:
                    assert x == y, (name, f.name)
            np.testing.assert_array_equal(a.residual, b.residual)
            np.testing.assert_array_equal(a.raw, b.raw)
    seq = runs["flex-seal-then-pressure"][1].evaluation.sequence
    assert [d["fault"] for d in seq["diagnoses"]] == ["flex_seal", "pressure"]


def test_gate_flags_codes_rows():
    rng = np.random.default_rng(2)
    f = rng.random((300, 6)) < 0.3
    valid = rng.random((300, 3)) < 0.9
    en = rng.random(300) < 0.8
    est_of = np.tile(np.arange(3), 2)
    got, code = gate_flags(f, est_of, valid, en)
    want = gate_reference(f, est_of, valid, en)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(code, (want * (1 << np.arange(6))).sum(axis=1))
    np.testing.assert_array_equal(
        changes(code), np.flatnonzero(np.any(np.diff(want.astype(np.int8), axis=0) != 0, 1)) + 1)
    with pytest.raises(ValueError, match="64 columns"):
        gate_flags(np.zeros((3, 65), dtype=bool))


def test_gate_flags_hold_while_unexcited_and_zero_while_dead():
    """By hand, one column: excited rows pass the flag, unexcited rows hold the last gated value
    (a settled flag is not cleared, a new one not raised), a dead estimator reads 0 and holds
    nothing over (after it the column holds 0 until an excited row); an informed row (the
    filter still knows the parameter) passes its flag also unexcited."""
    f = np.array([0, 1, 1, 0, 0, 1, 1, 0, 1], dtype=bool)[:, None]
    en = np.array([1, 1, 0, 0, 1, 0, 1, 0, 0], dtype=bool)
    valid = np.array([1, 1, 1, 1, 1, 1, 0, 1, 1], dtype=bool)[:, None]
    want = np.array([0, 1, 1, 1, 0, 0, 0, 0, 0], dtype=bool)[:, None]
    for compiled in (True, False):
        got = (gate_flags(f, np.array([0]), valid, en)[0] if compiled
               else gate_reference(f, np.array([0]), valid, en))
        np.testing.assert_array_equal(got, want)
    # informed rows are reassessed while unexcited: rows 3 and 8 pass the flag (0 and 1)
    inf = np.zeros_like(f)
    inf[[3, 8]] = True
    want = np.array([0, 1, 1, 0, 0, 0, 0, 0, 1], dtype=bool)[:, None]
    for compiled in (True, False):
        got = (gate_flags(f, np.array([0]), valid, en, informed=inf)[0] if compiled
               else gate_reference(f, np.array([0]), valid, en, inf))
        np.testing.assert_array_equal(got, want)


def test_excitation_monitor_compiled_equals_numpy(setup):
    """On a sine input with noise, an unexcited stretch, NaN and inf, chunk by chunk, at every
    sample and on the decimated indices a long study stores."""
    bank = setup[0]
    rng = np.random.default_rng(4)
    n_u = len(bank.input_names)
    n = 90_000                                        # the window is 0.2 s: 20,000 samples
    u = 0.5 * np.sin(np.arange(n)[:, None] * 0.05) + 1e-3 * rng.normal(size=(n, n_u))
    u[30_000:60_000] = 0.2                                          # an unexcited stretch
    u[rng.random(u.shape) < 1e-3] = np.nan
    u[777] = np.inf
    for d in (1, 3, 11):
        a, b = excitation_monitor(bank), excitation_monitor(bank)
        for s0 in range(0, len(u), 25_000):
            ch = u[s0:s0 + 25_000]
            k = np.arange(s0 + (-s0) % d, s0 + len(ch), d)
            want = b.update(ch, k, compiled=False)
            np.testing.assert_array_equal(a.update(ch, k), want)
        assert (a.unexcited_samples, a.total) == (b.unexcited_samples, b.total)
        assert a.excited_after_warmup == b.excited_after_warmup > 0
        assert (a.unexcited_since, a.last) == (b.unexcited_since, b.last)
        assert 0.1 < a.fraction_unexcited() < 0.9
        np.testing.assert_array_equal(a.state, b.state)
        assert a.state.size < 200            # constant memory: not the 20,000-sample window
    assert isinstance(ExcitationMonitor([1.0], 10).update(np.zeros((5, 1)), np.arange(5)),
                      np.ndarray)


def test_noise_monitor_compiled_equals_numpy_and_reads_white_noise():
    """Chunk by chunk (333, one sample, all), with NaN stretches, an infinite sample and a pair
    whose squared difference overflows: the C and the numpy monitor keep the same state bit for
    bit; white noise of std 20 on a channel declared at 1 reads noisy with level ~20, std 1
    does not, a channel without a declared noise never does."""
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.normal(0, 1, 5000), rng.normal(0, 20, 5000),
                         rng.normal(0, 20, 5000)])
    y[100:130, 0] = np.nan
    y[2000, 2] = np.inf
    y[3000, 1], y[3001, 1] = 1e200, -1e200
    for chunk in (333, 1, 5000):
        a = NoiseTracker(["a", "b", "c"], [1.0, 1.0, 0.0], 1000)
        b = NoiseTracker(["a", "b", "c"], [1.0, 1.0, 0.0], 1000)
        for i in range(0, 5000, chunk):
            a.update(y[i:i + chunk])
            b.update(y[i:i + chunk], compiled=False)
        np.testing.assert_array_equal(a.state, b.state)
        assert a.pos == b.pos == 0
        assert list(a.noisy) == [False, True, False]
        assert 19 < a.level[1] < 21 and 0.9 < a.level[0] < 1.1
