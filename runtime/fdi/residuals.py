"""Residuals, flags with persistence, and the diagnosis timeline.

Residual of estimator e and parameter p: ``r = theta_hat / theta_nominal - 1`` (relative deviation
from the nominal value).  A raw flag is ``|r| > threshold_p``.  A flag rises once the raw flag has
held for ``persistence_s`` and falls once it has been clear for ``clear_s`` (hysteresis in time).
The signature at each sample is the vector of flags in D-matrix column order; the candidate
diagnosis is :func:`~runtime.fdi.diagnosis.isolate` of it.  A candidate is *settled* once it has held
for ``settle_s``.  Two verdicts are reported:

* the **alarm**: the first fault candidate (not ``none``/``unknown``) that settled -- what an
  on-line monitor would announce first, and when;
* the **diagnosis**: the candidate of the last settled stretch, with the time it settled from.

Beside them, :mod:`runtime.fdi.sequence` lists the settled diagnoses in order (a fault that
follows a settled one is isolated on the flags the first does not explain), and
:func:`evidence` says whether a record is long enough for ``none`` to mean "no fault".

This is how the transient cross-coupling of the estimates is handled: after a beta step, the
estimators that see x (E1, E2) follow within ~15 ms while E3 takes longer, and E2's Ksd dips,
so for a while the signature resembles an LVDT failure.  The alarm may name it; the diagnosis
waits for the pattern that holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ehafdd.contract import samples

from .diagnosis import NONE, UNKNOWN, DMatrix, exact_match, isolate
from .sequence import sequence


def persist(raw: np.ndarray, n_on: int, n_off: int) -> np.ndarray:
    """Hysteresis in time of a boolean series: rise after ``n_on`` samples up, fall after ``n_off`` down.

    Parameters
    ----------
    raw : (n_t,) bool ndarray
    n_on, n_off : int >= 1

    Returns
    -------
    (n_t,) bool ndarray
    """
    raw = np.asarray(raw, dtype=bool)
    out = np.zeros_like(raw)
    if raw.size == 0:
        return out
    edges = np.flatnonzero(np.diff(raw.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [raw.size]])
    state = False
    for s, e in zip(starts, ends):
        level = raw[s]
        if level != state:
            need = n_on if level else n_off
            if e - s >= need:
                switch = s + need - 1
                out[s:switch] = state
                state = level
                out[switch:e] = state
            else:
                out[s:e] = state
        else:
            out[s:e] = state
    return out


@dataclass(frozen=True)
class Evaluation:
    """Residuals, flags and diagnosis along the stored samples (time first).

    ``residual`` and ``raw`` are computed from the estimates when first read (the figures read
    them; a campaign run never does).
    """

    t: np.ndarray                 # (n_t,) s
    flags: np.ndarray             # (n_t, n_params * n_est) bool, D-matrix column order
    valid: np.ndarray             # (n_t, n_est) bool, False once an estimator diverged
    timeline: list[tuple[float, str]]   # (time, candidate) at each change of the candidate
    diagnosis: str                # candidate of the last settled stretch (the run's verdict)
    settled_at: float | None      # start of that stretch: the diagnosis holds from here on
    first_alarm: str | None       # first fault candidate that held for settle_s (the alarm)
    first_alarm_at: float | None  # when that alarm was raised
    first_flag_at: float | None   # first time any flag was up
    signature: np.ndarray         # (n_params * n_est,) int: flags at the end of the settled stretch
    final_flags: np.ndarray       # (n_params * n_est,) int: flags at the last sample
    exact: str | None             # fault whose D-matrix row equals ``signature``
    invalid_estimators: list[str]
    sequence: dict | None = None  # faults in order (runtime.fdi.sequence.sequence)
    # what residual and raw derive from: estimates, nominal, thresholds, enabled, warmup_s
    inputs: tuple = field(default=(), repr=False, compare=False)

    @cached_property
    def residual(self) -> np.ndarray:
        """(n_t, n_params, n_est) relative residuals ``theta / nominal - 1``."""
        return _residual(self.inputs[0], self.inputs[1])

    @cached_property
    def raw(self) -> np.ndarray:
        """(n_t, n_params, n_est) bool: ``|r| > threshold``, valid, excited, after the warm-up."""
        _, _, thresholds, enabled, warmup_s = self.inputs
        return _raw(self.residual, thresholds, self.valid, enabled, self.t, warmup_s)


def _residual(estimates: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    return np.transpose(estimates / nominal - 1.0, (0, 2, 1))


def _raw(residual, thresholds, valid, enabled, t, warmup_s) -> np.ndarray:
    thr = np.asarray(thresholds, dtype=float)
    thr = thr[:, None] if thr.ndim == 1 else thr                         # (n_p, n_e)
    with np.errstate(invalid="ignore"):
        raw = np.abs(residual) > thr[None, :, :]
    raw &= valid[:, None, :]
    if enabled is not None:                 # no flag where the inputs do not excite the plant
        raw &= np.asarray(enabled, dtype=bool)[:, None, None]
    if len(t):
        raw[t < t[0] + warmup_s] = False
    return raw


def evaluate(dm: DMatrix, t: np.ndarray, estimates: np.ndarray, nominal: np.ndarray,
             thresholds: np.ndarray, valid: np.ndarray, persistence_s: float, clear_s: float,
             settle_s: float, dt: float, warmup_s: float = 0.0,
             enabled: np.ndarray | None = None, flags: np.ndarray | None = None,
             compiled: bool = True, memo: dict | None = None,
             informed: np.ndarray | None = None) -> Evaluation:
    """Flags and diagnosis from parameter estimates.

    Parameters
    ----------
    t : (n_t,) sample times, s (uniform step ``dt``)
    estimates : (n_t, n_est, n_params) parameter estimates, SI
    nominal : (n_params,) nominal values, SI
    thresholds : (n_params,) or (n_params, n_est) relative thresholds (``inf``: no flag)
    valid : (n_t, n_est) False where an estimator is dead (diverged, or warming up after a
        recovery): its flags read 0 and its columns are unknown to the isolation
    enabled : (n_t,) optional, False where the inputs do not excite the plant: there the flags
        hold their previous values (lost excitation neither raises nor clears a flag)
    flags : (n_t, n_params * n_est) bool, optional
        Flags already evaluated with persistence at every sample (the compiled loop's); they
        are only gated by ``valid`` and ``enabled`` here.  Without it the flags are evaluated
        from the stored estimates with :func:`persist` (and gated the same way).  Also taken as (n_t, n_est, n_params),
        the layout the compiled loop returns (read in column order without a copy).
    compiled : bool
        Gate the given flags and find their changes in C (:func:`runtime.fdi.compiled.gate_flags`,
        the same result); False: with numpy (the reference).
    informed : optional, the layout of ``flags``
        Where the filter still knows the parameter (the compiled loop's, with its flags): such
        a flag is reassessed also where the inputs do not excite the plant.
    memo : dict, optional
        The candidates of signatures already isolated, shared between calls with the same
        ``dm`` (a campaign worker's runs; :meth:`runtime.engine.bank.Bank.cached`): isolation
        is a function of the D-matrix and the signature only.
    """
    n_t, n_e, n_p = estimates.shape
    memo = {} if memo is None else memo
    valid = np.asarray(valid, dtype=bool)
    all_live = bool(valid.all())
    if flags is not None and np.ndim(flags) == 3:
        if np.shape(flags) != (n_t, n_e, n_p):
            raise ValueError(f"flags: expected (n_t, n_est, n_params) = {(n_t, n_e, n_p)}, got "
                             f"{np.shape(flags)}")
        src = np.arange(n_e * n_p).reshape(n_e, n_p).T.reshape(-1)    # column p * n_e + e
        if compiled and n_p * n_e <= 64:
            flags = np.reshape(flags, (n_t, n_e * n_p))
            if informed is not None:
                informed = np.reshape(informed, (n_t, n_e * n_p))
        else:
            flags, src = np.transpose(flags, (0, 2, 1)).reshape(n_t, -1), None
            if informed is not None:
                informed = np.transpose(informed, (0, 2, 1)).reshape(n_t, -1)
    else:
        src = None
    est_of = np.tile(np.arange(n_e), n_p)
    if flags is None:
        raw = _raw(_residual(estimates, nominal), thresholds, valid, None, t, warmup_s)
        n_on = samples(persistence_s, dt, 1)
        n_off = samples(clear_s, dt, 1)
        flags = np.zeros((n_t, n_p * n_e), dtype=bool)
        for p in range(n_p):
            for e in range(n_e):
                flags[:, p * n_e + e] = persist(raw[:, p, e], n_on, n_off)
    excited = None if enabled is None or np.all(enabled) else np.asarray(enabled, dtype=bool)
    if compiled and n_p * n_e <= 64:
        # the compiled loop's flags, gated (and each row coded, so changes are one comparison)
        from .compiled import changes, gate_flags
        flags, code = gate_flags(flags, est_of, None if all_live else valid, excited, src,
                                 None if excited is None else informed)
        change = changes(code)
        any_flag = np.flatnonzero(code)
    else:
        flags = gate_reference(np.asarray(flags, dtype=bool), est_of,
                               None if all_live else valid, excited,
                               None if excited is None else informed)
        change = np.flatnonzero(np.any(np.diff(flags.astype(np.int8), axis=0) != 0, axis=1)) + 1
        any_flag = np.flatnonzero(flags.any(axis=1))
    dead = None
    if not all_live:          # the candidate also changes where an estimator dies or rejoins
        dead = ~valid
        live_change = np.flatnonzero(np.any(valid[1:] != valid[:-1], axis=1)) + 1
        change = np.union1d(change, live_change).astype(np.int64)
    # candidate diagnosis at each change of the signature (or of the live estimators)
    idx = np.concatenate([[0], change]) if n_t else np.array([], dtype=int)
    timeline, cand_at = [], []
    seen = memo.setdefault("isolate", {})
    for i in idx:
        d = None if dead is None or not dead[i].any() else dead[i]
        key = flags[i].tobytes() if d is None else flags[i].tobytes() + b"|" + d.tobytes()
        c = seen.get(key)                   # a signature seen before has the same candidate
        if c is None:
            c = seen[key] = isolate(dm, flags[i], d)
        if not timeline or timeline[-1][1] != c:
            timeline.append((float(t[i]), c))
            cand_at.append(int(i))
    n_settle = samples(settle_s, dt, 1)
    runs = []                                   # (start index, end index, candidate)
    for j, (i0, (_, c)) in enumerate(zip(cand_at, timeline)):
        i1 = cand_at[j + 1] if j + 1 < len(cand_at) else n_t
        runs.append((i0, i1, c))
    settled = [r for r in runs if r[1] - r[0] >= n_settle]
    alarm = next((r for r in settled if r[2] not in (NONE, UNKNOWN)), None)
    first_alarm = alarm[2] if alarm else None
    first_alarm_at = float(t[alarm[0] + n_settle - 1]) if alarm else None
    dead_end = n_t > 0 and dead is not None and bool(dead[-1].any())
    if settled:
        i0, i1, diagnosis = settled[-1]
        signature = flags[i1 - 1].astype(int)
        settled_at = float(t[i0]) if diagnosis not in (NONE, UNKNOWN) else None
    else:
        diagnosis = isolate(dm, flags[-1], dead[-1] if dead_end else None) if n_t else NONE
        signature = flags[-1].astype(int) if n_t else np.zeros(n_p * n_e, dtype=int)
        settled_at = None
    final_flags = flags[-1].astype(int) if n_t else np.zeros(n_p * n_e, dtype=int)
    invalid = [dm.estimators[e] for e in range(n_e) if not valid[:, e].all()]
    if dead_end and diagnosis == NONE:    # a dead estimator at the end is no "no fault"
        diagnosis = UNKNOWN
    seq = sequence(dm, t, flags, n_settle, change, memo.setdefault("sequence", {}), dead)
    if dead_end and seq["diagnosis"] == NONE:
        seq["diagnosis"] = UNKNOWN
    return Evaluation(t, flags, valid, timeline, diagnosis, settled_at,
                      first_alarm, first_alarm_at,
                      float(t[any_flag[0]]) if any_flag.size else None,
                      signature, final_flags, exact_match(dm, signature), invalid, seq,
                      (estimates, nominal, thresholds, enabled, warmup_s))


def gate_reference(flags: np.ndarray, est_of, valid: np.ndarray | None,
                   enabled: np.ndarray | None, informed: np.ndarray | None = None
                   ) -> np.ndarray:
    """:func:`runtime.fdi.compiled.gate_flags` with numpy (the reference): 0 where the column's
    estimator is not live, the flag where the sample is excited or the column informed, else
    the previous gated value (held; 0 before the first)."""
    n_t, n_c = flags.shape
    dead = (np.zeros((n_t, n_c), dtype=bool) if valid is None
            else ~np.asarray(valid, dtype=bool)[:, np.asarray(est_of)])
    exc = (np.ones(n_t, dtype=bool) if enabled is None else np.asarray(enabled, dtype=bool))
    reset = dead | exc[:, None]
    if informed is not None:
        reset |= np.asarray(informed, dtype=bool)
    value = flags & ~dead
    rows = np.where(reset, np.arange(n_t)[:, None], -1)
    last = np.maximum.accumulate(rows, axis=0)
    return np.where(last >= 0, value[np.maximum(last, 0), np.arange(n_c)[None, :]], False)


def evidence(n_samples: int, period: float, t_first: float, warmup_s: float,
             persistence_s: float, settle_s: float, fault_start: float | None = None) -> dict:
    """Is there enough data for a ``none`` verdict to mean "no fault"?

    A flag can only rise after the warm-up (``warmup_s``) and after its raw flag has held for
    ``persistence_s``; a diagnosis only settles after holding for ``settle_s``.  A record shorter
    than ``warmup_s + persistence_s + settle_s`` cannot show a settled fault at all, and neither
    can a fault followed by less than that much data (the filters must first follow the faulty
    parameter, as they converge after start-up): ``none`` there is no evidence, not a result.

    Parameters
    ----------
    n_samples : int
        Samples in the record (at ``period``).
    period : float
        Sample period, s.
    t_first : float
        Time of the first sample, s.
    warmup_s, persistence_s, settle_s : float
        The bank's residual settings.
    fault_start : float, optional
        Start of a (known) fault, s.

    Returns
    -------
    dict
        ``sufficient`` (bool), ``needed_s`` and ``needed_samples`` (the span and the samples it
        takes), ``recorded_s``/``recorded_samples``, ``after_fault_s``/``after_fault_samples``
        (None without a fault), and ``reason`` (None when sufficient).

    Examples
    --------
    >>> e = evidence(1, 1e-5, 0.0, 0.03, 0.005, 0.02)
    >>> e["sufficient"], e["needed_samples"], e["reason"][:40]
    (False, 5501, 'the data span 0 s (1 sample); a diagnosi')
    """
    need = warmup_s + persistence_s + settle_s
    need_n = int(math.ceil(need / period - 1e-6)) + 1          # samples spanning ``need``
    span = max(0, n_samples - 1) * period
    out = {"sufficient": True, "needed_s": round(need, 12), "needed_samples": need_n,
           "recorded_s": round(span, 12), "recorded_samples": int(n_samples),
           "after_fault_s": None, "after_fault_samples": None, "reason": None}
    rule = (f"a diagnosis needs warm-up {warmup_s:g} s + persistence {persistence_s:g} s + "
            f"settling {settle_s:g} s = {need:g} s ({need_n} samples at T = {period:g} s)")
    if span < need - 0.5 * period:
        out["sufficient"] = False
        out["reason"] = (f"the data span {span:g} s ({n_samples} sample"
                         f"{'s' if n_samples != 1 else ''}); {rule}; record (or run) at least "
                         f"{need:g} s")
    elif fault_start is not None:
        t_end = t_first + span
        after = max(0.0, t_end - max(fault_start, t_first))
        k = int(round(after / period)) + 1 if t_end >= fault_start else 0
        out["after_fault_s"], out["after_fault_samples"] = round(after, 12), k
        if after < need - 0.5 * period:
            out["sufficient"] = False
            out["reason"] = (f"the fault at {fault_start:g} s is followed by {after:g} s "
                             f"({k} samples) of data; {rule} after it; run at least "
                             f"{max(fault_start, t_first) + need - t_first:g} s")
    return out
