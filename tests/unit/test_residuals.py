"""Flag persistence and the settled diagnosis, against a plain reference loop."""

import numpy as np
import pytest

from runtime.fdi.diagnosis import dmatrix_from_manifest
from runtime.contract.loader import load_manifest
from runtime.fdi.residuals import evaluate, persist


def persist_reference(raw, n_on, n_off):
    out, state, run = [], False, 0
    prev = None
    for r in raw:
        run = run + 1 if r == prev else 1
        prev = r
        if r != state and run >= (n_on if r else n_off):
            state = r
        out.append(state)
    return np.array(out)


@pytest.mark.parametrize("seed", range(20))
def test_persist_matches_reference(seed):
    rng = np.random.default_rng(seed)
    raw = rng.random(400) < rng.uniform(0.2, 0.8)
    raw = np.repeat(raw, rng.integers(1, 6, size=raw.size))
    n_on, n_off = int(rng.integers(1, 8)), int(rng.integers(1, 8))
    np.testing.assert_array_equal(persist(raw, n_on, n_off), persist_reference(raw, n_on, n_off))


def _eval(est, **kw):
    dm = dmatrix_from_manifest(load_manifest("eha"))
    n = est.shape[0]
    t = np.arange(n) * 1e-3
    args = dict(nominal=np.array([1.0, 1.0]), thresholds=np.array([0.2, 0.35]),
                valid=np.ones((n, 3), bool), persistence_s=0.005, clear_s=0.005, settle_s=0.02,
                dt=1e-3)
    args.update(kw)
    return evaluate(dm, t, est, **args)


def test_transient_pattern_does_not_become_the_diagnosis():
    n = 400
    est = np.ones((n, 3, 2))
    est[100:, 0, 1] = 0.2            # beta: E1 and E2 follow at once ...
    est[100:, 1, 1] = 0.2
    est[100:250, 1, 0] = 0.5         # ... E2's Ksd dips for a while (cross-coupling)
    est[200:, 2, 1] = 0.2            # ... and E3 follows 100 samples later
    ev = _eval(est)
    assert ev.first_alarm == "lvdt"                 # what an on-line monitor would say first
    assert ev.diagnosis == "bulk_modulus"           # the pattern that holds
    assert ev.signature.tolist() == [0, 0, 0, 1, 1, 1]
    # all BM flags up from 0.204 (E3 follows at 0.2 + persistence): the paper reads that as
    # bulk_modulus even while E2's FS flag is still up
    assert ev.settled_at == pytest.approx(0.204, abs=1e-9)
    assert ev.first_flag_at == pytest.approx(0.104, abs=1e-9)


def test_short_blip_is_not_a_flag_and_warmup_suppresses_startup():
    n = 300
    est = np.ones((n, 3, 2))
    est[100:103, 0, 0] = 2.0         # 3 samples < persistence of 5
    est[0:20, 1, 0] = 3.0            # start-up transient, inside the warm-up
    ev = _eval(est, warmup_s=0.03)
    assert ev.diagnosis == "none" and ev.first_flag_at is None


def test_diverged_estimator_is_reported():
    n = 200
    est = np.ones((n, 3, 2))
    valid = np.ones((n, 3), bool)
    valid[50:, 2] = False
    ev = _eval(est, valid=valid)
    assert ev.invalid_estimators == ["E3"] and ev.diagnosis == "unknown"
