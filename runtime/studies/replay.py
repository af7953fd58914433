"""A recording through the bank (:func:`replay`): recorded inputs and measurements at the
recording's rate, the bank predicting between its samples."""

from __future__ import annotations

import numpy as np

from ..engine.bank import Bank
from ..fdi.health import DropoutTracker, sanitize
from ..io.recording import to_model_rate
from .data import CHUNK, StudyData, _decimation
from .evaluation import evaluate_bank
from .monitors import channel_ranges, excitation_monitor, noise_tracker, stuck_tracker


def replay(bank: Bank, t: np.ndarray, data: np.ndarray, ratio: int = 1) -> StudyData:
    """Run the bank on recorded data (columns: the bank's inputs, then its measurements).

    ``ratio`` is the recording's sample period in model steps T: between two recorded samples
    the bank takes ``ratio - 1`` prediction steps without a measurement, its inputs interpolated
    (:func:`runtime.recording.to_model_rate`).  Those steps are not missing samples: the
    ``missing`` counters and the dropout tracker count recorded samples only.
    """
    n_u = len(bank.input_names)
    n_rec = len(t)
    n = (n_rec - 1) * ratio + 1 if n_rec else 0
    d = _decimation(n)
    state = bank.initial_state()
    est, nis, ks, fl, inf = [], [], [], [], []
    fset = bank.flag_settings()
    drop = DropoutTracker(bank.input_names + bank.measurement_names, bank.T * ratio)
    stuck = stuck_tracker(bank)
    noise = noise_tracker(bank)
    exc, excited = excitation_monitor(bank), []
    lo, hi = channel_ranges(bank)
    data, rejected = sanitize(data, lo, hi)    # a bad value is a missing sample
    rows = max(1, CHUNK // ratio)
    u_hold = np.full(n_u, np.nan)
    for a in range(0, n_rec, rows):
        b = min(n_rec, a + rows)
        u_next = data[b, :n_u] if b < n_rec else None
        u, y, _, u_hold = to_model_rate(data[a:b, :n_u], data[a:b, n_u:], ratio, u_hold, u_next)
        run = bank.run(u, y, state=state, decimate=d, keep_P=False, flags=fset, keep_nu=False)
        fl.append(run.flags)
        inf.append(run.informed)
        drop.update(data[a:b])
        stuck.update(data[a:b])
        noise.update(data[a:b])
        excited.append(exc.update(u, run.k))
        est.append(run.x)
        nis.append(run.nis)
        ks.append(run.k)
    k = np.concatenate(ks)
    estimates = np.concatenate(est)
    ts = t[0] + k * bank.T
    ev = evaluate_bank(bank, ts, estimates, run.status, run.diverged_k, k, d * bank.T,
                       np.concatenate(excited), np.concatenate(fl) if fset is not None else None,
                       np.concatenate(inf) if fset is not None else None)
    missing = run.missing if ratio == 1 else _recorded_missing(bank, data[:, n_u:], ratio, n,
                                                                run.status, run.diverged_k)
    return StudyData(ts, estimates, np.concatenate(nis), None, [], ev, run.status, run.diverged_k,
                     missing, d, n, drop, exc, None, None, stuck, rejected, noise, (t, data))


def _recorded_missing(bank: Bank, y: np.ndarray, ratio: int, n: int, status,
                      diverged_k) -> np.ndarray:
    """Per estimator and measurement, the missing recorded samples it met (as the compiled loop
    counts them at the model rate: updates from the second step on, until it diverged)."""
    missing = np.zeros((len(bank.names), len(bank.measurement_names)), dtype=np.int64)
    step = np.arange(len(y)) * ratio
    for e, entry in enumerate(bank.manifest["bank"]):
        end = int(diverged_k[e]) if status[e] else n
        rows = (step >= 1) & (step < end)
        for name in entry["measurements"]:
            j = bank.measurement_names.index(name)
            missing[e, j] = int(np.isnan(y[rows, j]).sum())
    return missing
