"""Residual tests beyond the paper's fixed threshold, their flags, isolation and threshold design.

The tests, each evaluated on the stored histories of one run (time first):

``threshold``  the paper's test: ``|r| > threshold_p`` held for ``persistence_s``
               (:mod:`runtime.fdi.residuals`; its verdict is the run's ``StudyData.evaluation``).
``cusum``      two-sided CUSUM of the normalised parameter residual ``z = r / scale_p``
               (``r = theta_hat / theta_nominal - 1``; ``scale_p`` defaults to the paper's
               threshold, so ``z = 1`` is where the paper's test flags).
``glr``        windowed generalised likelihood ratio for a change of the mean of ``z``.
``nis``        the windowed mean of each estimator's normalised innovation squared, a chi-square
               statistic with ``df = n_z`` (the estimator's number of measurements) per sample.

The parameter tests raise one flag per estimator and parameter (the D-matrix columns ``FS1 ..
BM3``); the NIS test one flag per estimator (``NIS1 .. NIS3``).  The D-matrix gains those columns,
derived from the bank's structure in one place (:func:`runtime.fdi.diagnosis.extended_dmatrix`),
and every test's flags go through the same isolation (the paper's logic) and the same settling
rule as the paper's test (:func:`settle`).  ``combined`` joins the flags of the tests listed in
``[detectors] combine``.  The tests' settings are read by :mod:`runtime.io.detector_config`;
threshold design is :mod:`runtime.fdi.design`.
"""

from __future__ import annotations

import math

import numpy as np

from ehafdd.contract import samples

from ..errors import shown
from ..io.detector_config import PARAMETER_TESTS, DetectorConfig
from .diagnosis import NONE, UNKNOWN, isolate_columns
from .residuals import persist



# -- test statistics -------------------------------------------------------------------------------

def _finite(z) -> np.ndarray:
    z = np.asarray(z, dtype=float)
    if np.isfinite(z).all():
        return z
    return np.nan_to_num(z, nan=0.0, posinf=1e300, neginf=-1e300)


def cusum(z: np.ndarray, drift: float, dt: float, start: int = 0) -> np.ndarray:
    """Two-sided CUSUM of a normalised residual, in continuous-time scaling.

    Parameters
    ----------
    z : (n_t, ...) ndarray
        Normalised residual (NaN counts as 0).
    drift : float
        The reference value nu: the statistic grows while ``|z| > nu``.
    dt : float
        Sample period, s.
    start : int
        The statistics are 0 before this sample and start from 0 at it.

    Returns
    -------
    (n_t, ...) ndarray
        ``max(g+, g-)`` with ``g+_k = max(0, g+_{k-1} + (z_k - nu) dt)`` and
        ``g-_k = max(0, g-_{k-1} + (-z_k - nu) dt)`` (units of z times seconds).

    Notes
    -----
    The recursion is evaluated in closed form (Lindley): with ``C_k = sum_{i=start..k} x_i``,
    ``g_k = C_k - min(0, min_{j<=k} C_j)``, which vectorises.
    """
    z = _finite(z)
    out = np.zeros_like(z)
    if start >= len(z):
        return out
    best = np.zeros_like(z[start:])
    for sign in (1.0, -1.0):
        x = (sign * z[start:] - drift) * dt
        c = np.cumsum(x, axis=0)
        g = c - np.minimum(0.0, np.minimum.accumulate(c, axis=0))
        np.maximum(best, g, out=best)
    out[start:] = best
    return out


def glr_mean_shift(z: np.ndarray, window: int, dt: float, start: int = 0) -> np.ndarray:
    """Windowed GLR statistic for a change of the mean of a normalised residual.

    Parameters
    ----------
    z : (n_t, ...) ndarray
        Normalised residual (NaN counts as 0), zero mean before a change.
    window : int
        Longest change age considered, samples (>= 1).
    dt : float
        Sample period, s.
    start : int
        First sample the test sees.

    Returns
    -------
    (n_t, ...) ndarray
        ``g_k = max_{1 <= m <= min(window, k - start + 1)} dt (sum_{i=k-m+1..k} z_i)^2 / (2 m)``:
        the log-likelihood ratio of a mean shift of unknown size that began ``m`` samples ago, for a
        white residual of unit spectral density (units of z^2 times seconds).  0 before ``start``.
    """
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {shown(window)}")
    z = _finite(z)
    out = np.zeros_like(z)
    n = len(z) - start
    if n <= 0:
        return out
    s = np.concatenate([np.zeros((1,) + z.shape[1:]), np.cumsum(z[start:], axis=0)])
    g = np.zeros((n,) + z.shape[1:])
    buf = np.empty_like(g)
    for m in range(1, min(window, n) + 1):
        b = buf[:n - m + 1]
        np.subtract(s[m:], s[:-m], out=b)      # sums of the last m samples, ending at m-1 ..
        np.multiply(b, b, out=b)
        np.divide(b, m, out=b)
        np.maximum(g[m - 1:], b, out=g[m - 1:])
    out[start:] = 0.5 * dt * g
    return out


def windowed_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` samples (NaN counts as 0); NaN until the first full window."""
    x = np.asarray(x, dtype=float)
    x = np.where(np.isnan(x), 0.0, x)
    out = np.full(x.shape, np.nan)
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {shown(window)}")
    if window > len(x):
        return out
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    out[window - 1:] = (c[window:] - c[:-window]) / window
    return out


def window_min(x: np.ndarray, window: int) -> np.ndarray:
    """``y_k = min(x_{k-window+1} .. x_k)`` along axis 0; -inf until the first full window.

    Doubling (a sparse table) keeps it O(n log window).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = np.full(x.shape, -np.inf)
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {shown(window)}")
    if window > n:
        return out
    m, span = x, 1
    while 2 * span <= window:
        m = np.minimum(m[:-span], m[span:])            # m[i] = min(x[i .. i + 2 span - 1])
        span *= 2
    k = n - window + 1
    out[window - 1:] = np.minimum(m[:k], m[window - span:window - span + k])
    return out


def persisted_peaks(stat: np.ndarray, n_on: int, split: int) -> tuple[np.ndarray, np.ndarray]:
    """Largest threshold a flag with persistence ``n_on`` would exceed, before and from ``split``.

    A flag ``stat > h`` held for ``n_on`` samples rises iff some window of ``n_on`` samples has its
    minimum above ``h``; so ``max_k window_min(stat, n_on)_k`` is the exact boundary: the flag
    rises for every ``h`` below it and never above.  ``pre`` takes the windows ending before
    sample ``split``, ``post`` those ending at or after it; -inf where there is none.

    Returns
    -------
    pre, post : (n_cols,) ndarray
    """
    wm = window_min(stat, n_on)
    pre = wm[:split].max(axis=0) if split > 0 else np.full(stat.shape[1:], -np.inf)
    post = wm[split:].max(axis=0) if split < len(stat) else np.full(stat.shape[1:], -np.inf)
    return pre, post


def settle(t: np.ndarray, flags: np.ndarray, isolate_fn, n_settle: int,
           invalid: bool = False, compiled: bool = False, memo: dict | None = None) -> dict:
    """The settled diagnosis of a flag history, by the rule of :func:`runtime.fdi.residuals.evaluate`.

    Parameters
    ----------
    t : (n_t,) ndarray
    flags : (n_t, n_cols) bool ndarray
    isolate_fn : callable
        Signature row -> candidate.
    n_settle : int
        Samples a candidate must hold to settle.
    invalid : bool
        An estimator diverged: a ``none`` verdict becomes ``unknown``.
    compiled : bool
        Find the changes of the flags in C (:func:`runtime.fdi.compiled.gate_flags`; the same).
    memo : dict, optional
        Signatures already isolated -> candidate, shared between calls with the same
        ``isolate_fn`` (keys: the row's bytes, or its code when ``compiled``).

    Returns
    -------
    dict
        ``diagnosis`` (candidate of the last settled stretch), ``settled_at`` (its start, for a
        fault), ``alarm``/``alarm_at`` (first settled fault candidate and when it settled),
        ``first_flag_at``.
    """
    n_t = len(t)
    if n_t == 0:
        return _settled(t, [], [], None, n_settle, invalid, None)
    if compiled and flags.shape[1] <= 64:
        from .compiled import gate_flags
        _, code = gate_flags(flags)
        return settle_coded(t, code, flags.shape[1], isolate_fn, n_settle, invalid, memo)
    f8 = flags.astype(np.int8)
    change = np.flatnonzero(np.any(np.diff(f8, axis=0) != 0, axis=1)) + 1
    anyf = np.flatnonzero(flags.any(axis=1))
    idx = np.concatenate([[0], change])
    seen = {} if memo is None else memo

    def candidate(i):
        key = flags[i].tobytes()            # a signature seen before has the same candidate
        c = seen.get(key)
        if c is None:
            c = seen[key] = isolate_fn(flags[i])
        return c
    return _settled(t, [int(i) for i in idx], [candidate(i) for i in idx],
                    lambda: candidate(n_t - 1), n_settle, invalid, anyf)


def settle_coded(t: np.ndarray, code: np.ndarray, n_cols: int, isolate_fn, n_settle: int,
                 invalid: bool = False, memo: dict | None = None) -> dict:
    """:func:`settle` of the flag history whose rows are coded as integers (``code[k] = sum_c
    flags[k, c] << c``, :func:`runtime.fdi.compiled.gate_flags`; ``n_cols`` <= 64 columns):
    the same result.  ``memo``: code -> candidate, shared between calls with the same
    ``isolate_fn``."""
    n_t = len(t)
    if n_t == 0:
        return _settled(t, [], [], None, n_settle, invalid, None)
    from .compiled import changes
    idx = [0] + changes(code).tolist()
    seen = {} if memo is None else memo

    def candidate(v: int):
        c = seen.get(v)
        if c is None:
            c = seen[v] = isolate_fn(np.array([(v >> j) & 1 for j in range(n_cols)], dtype=bool))
        return c
    codes = code[idx].tolist()
    return _settled(t, idx, [candidate(v) for v in codes], lambda: candidate(int(code[-1])),
                    n_settle, invalid, np.flatnonzero(code))


def _settled(t, idx, cands_at, last, n_settle: int, invalid: bool, anyf) -> dict:
    """The rule of :func:`settle` from the candidates ``cands_at`` at the rows ``idx`` where the
    flags change (``last()``: the candidate of the last row; ``anyf``: rows with a flag)."""
    n_t = len(t)
    if n_t == 0:
        return {"diagnosis": NONE, "settled_at": None, "alarm": None, "alarm_at": None,
                "first_flag_at": None}
    cands, starts = [], []
    for i, c in zip(idx, cands_at):
        if not cands or cands[-1] != c:
            cands.append(c)
            starts.append(i)
    ends = starts[1:] + [n_t]
    settled = [(a, b, c) for a, b, c in zip(starts, ends, cands) if b - a >= n_settle]
    alarm = next((r for r in settled if r[2] not in (NONE, UNKNOWN)), None)
    if settled:
        i0, _, diagnosis = settled[-1]
        settled_at = float(t[i0]) if diagnosis not in (NONE, UNKNOWN) else None
    else:
        diagnosis, settled_at = last(), None
    if invalid and diagnosis in (NONE, UNKNOWN):
        diagnosis = UNKNOWN
    return {"diagnosis": diagnosis, "settled_at": settled_at,
            "alarm": alarm[2] if alarm else None,
            "alarm_at": float(t[alarm[0] + n_settle - 1]) if alarm else None,
            "first_flag_at": float(t[anyf[0]]) if anyf.size else None}


# -- evaluating one run ---------------------------------------------------------------------------

def _t(x):
    return None if x is None else round(float(x), 9)


def _peaks(pre, post) -> dict:
    conv = (lambda a: [None if not np.isfinite(v) else float(v) for v in a])
    return {"pre": conv(pre), "post": conv(post)}


def evaluate_run(data, bank, detectors: DetectorConfig, fault_start: float | None,
                 compiled: bool = True) -> dict:
    """Every test's verdict on one run, and the peaks the ROC sweep and threshold design need.

    Parameters
    ----------
    data : runtime.studies.data.StudyData
        What :func:`runtime.studies.simulate.simulate` returned (histories time first, SI).
    bank : runtime.engine.bank.Bank
    detectors : DetectorConfig
    fault_start : float or None
        Start of the fault, s (None for a fault-free run).
    compiled : bool
        Compute the statistics, peaks and flags in C (:mod:`runtime.fdi.compiled`, the same
        numbers); False: with the numpy functions of this module (the reference).

    Returns
    -------
    dict
        ``tests``: per test ``diagnosis``, ``alarm``, ``alarm_at_s``, ``settled_at_s``,
        ``first_flag_at_s``, ``detect_at_s`` (first time at or after the fault start with a flag
        up), ``false_alarm`` (a flag before the fault start, or at all in a fault-free run);
        ``peaks``: per test and column the persisted peak of the statistic before and from the
        fault start (:func:`persisted_peaks`), JSON-ready.
    """
    man = bank.manifest
    rc = bank.config.residuals
    idx = man.parameter_indices
    nominal = np.array([p.nominal for p in man.parameters])
    scale = np.array([detectors.scale[p.name] for p in man.parameters])
    xdm = bank.extended_dmatrix()      # less any flag the configuration switched off
    dm = xdm.base
    n_e, n_p = len(dm.estimators), len(dm.parameters)
    n_pc = n_p * n_e
    t = data.t
    n_t = len(t)
    dt = data.decimate * bank.T
    ev = data.evaluation
    first_invalid = np.full(n_e, n_t, dtype=np.int64)
    for e in range(n_e):
        if data.status[e]:
            first_invalid[e] = np.searchsorted(t, data.diverged_k[e] * bank.T - 0.5 * bank.T,
                                               side="left")
    invalid = bool((first_invalid < n_t).any())
    k_warm = int(np.searchsorted(t, t[0] + rc.warmup_s, side="left")) if n_t else 0
    start = fault_start if fault_start is not None else math.inf
    split = int(np.searchsorted(t, start, side="left"))
    n_on_thr = samples(rc.persistence_s, dt, 1)

    # the other tests on the detector grid (every d-th stored sample)
    d = samples(detectors.period_s, dt, 1)
    tg = t[::d]
    n_g = len(tg)
    dtg = d * dt
    kw = -(-k_warm // d)                                   # first grid sample after warm-up
    split_g = int(np.searchsorted(tg, start, side="left"))
    n_settle = samples(rc.settle_s, dtg, 1)
    cfg = {name: detectors.test(name) for name in ("cusum", "glr", "nis")}
    n_on = {name: samples(c.persistence_s, dtg, 1) for name, c in cfg.items()}
    n_off = {name: samples(c.clear_s, dtg, 1) for name, c in cfg.items()}
    glr_w = samples(detectors.glr.window_s, dtg, 1)
    nis_w = samples(detectors.nis.window_s, dt, 1)
    if compiled and n_t:
        from .compiled import detector_statistics
        peaks, flags = detector_statistics(
            data.estimates, data.nis, idx, nominal, scale, first_invalid, k_warm, split,
            n_on_thr, d, kw, split_g, detectors.cusum.drift, dtg, glr_w, nis_w,
            {name: c.threshold for name, c in cfg.items()}, n_on, n_off)
    else:
        valid = np.arange(n_t)[:, None] < first_invalid[None, :]
        peaks, flags = _statistics(data.estimates, data.nis, idx, nominal, scale, valid,
                                   invalid, k_warm, split, n_on_thr, d, kw, split_g,
                                   detectors.cusum.drift, dtg, glr_w, nis_w, cfg, n_on, n_off)

    def first_after(tt, fl, sp):
        flat = fl[sp:].reshape(-1)              # the first flag up, row-major: its row
        i = int(np.argmax(flat)) if flat.size else 0
        return _t(tt[sp + i // fl.shape[1]]) if flat.size and flat[i] else None

    out_peaks = {name: _peaks(*peaks[name]) for name in ("threshold", "cusum", "glr", "nis")}
    out_tests = {"threshold": {
        "diagnosis": ev.diagnosis, "alarm": ev.first_alarm, "alarm_at_s": _t(ev.first_alarm_at),
        "settled_at_s": _t(ev.settled_at), "first_flag_at_s": _t(ev.first_flag_at),
        "detect_at_s": first_after(ev.t, ev.flags, split),
        "false_alarm": bool(ev.flags[:split].any())}}
    flags["threshold"] = ev.flags[::d]
    n_cols = n_pc + n_e
    if compiled and n_cols <= 64:
        # each test's flags coded per row (the NIS columns after the parameter columns): the
        # settling, the first flags and the false alarms read the codes; the candidates of
        # signatures isolated before are kept per configuration and column mask
        from .compiled import gate_flags
        code = {name: gate_flags(flags[name])[1] for name in PARAMETER_TESTS}
        code["nis"] = gate_flags(flags["nis"])[1] << np.uint64(n_pc)
        code["combined"] = np.bitwise_or.reduce([code[c] for c in detectors.combine])
        for name in ("cusum", "glr", "nis", "combined"):
            cols = xdm.mask([name] if name != "combined" else detectors.combine)
            memo = bank.cached(("isolate_columns", cols.tobytes()), dict)
            cd = code[name]
            v = settle_coded(tg, cd, n_cols, lambda row, m=cols: isolate_columns(xdm, row, m),
                             n_settle, invalid, memo)
            hit = np.flatnonzero(cd[split_g:])
            out_tests[name] = {
                "diagnosis": v["diagnosis"], "alarm": v["alarm"], "alarm_at_s": _t(v["alarm_at"]),
                "settled_at_s": _t(v["settled_at"]), "first_flag_at_s": _t(v["first_flag_at"]),
                "detect_at_s": _t(tg[split_g + hit[0]]) if hit.size else None,
                "false_alarm": bool(cd[:split_g].any())}
        return {"tests": out_tests, "peaks": out_peaks,
                "invalid_estimators": [dm.estimators[e] for e in range(n_e)
                                       if first_invalid[e] < n_t]}
    full = {}
    for name in PARAMETER_TESTS:
        full[name] = np.hstack([flags[name], np.zeros((n_g, n_e), dtype=bool)])
    full["nis"] = np.hstack([np.zeros((n_g, n_pc), dtype=bool), flags["nis"]])
    full["combined"] = np.logical_or.reduce([full[c] for c in detectors.combine])
    for name in ("cusum", "glr", "nis", "combined"):
        cols = xdm.mask([name] if name != "combined" else detectors.combine)
        fl = full[name]
        v = settle(tg, fl, lambda row, m=cols: isolate_columns(xdm, row, m), n_settle, invalid,
                   compiled)
        out_tests[name] = {
            "diagnosis": v["diagnosis"], "alarm": v["alarm"], "alarm_at_s": _t(v["alarm_at"]),
            "settled_at_s": _t(v["settled_at"]), "first_flag_at_s": _t(v["first_flag_at"]),
            "detect_at_s": first_after(tg, fl, split_g), "false_alarm": bool(fl[:split_g].any())}
    return {"tests": out_tests, "peaks": out_peaks,
            "invalid_estimators": [dm.estimators[e] for e in range(n_e) if first_invalid[e] < n_t]}


def _statistics(estimates, nis, idx, nominal, scale, valid, invalid, k_warm, split, n_on_thr, d,
                kw, split_g, drift, dtg, glr_w, nis_w, cfg, n_on, n_off):
    """The numpy reference of :func:`runtime.fdi.compiled.detector_statistics` (same arguments
    but ``valid`` (n_t, n_e) bool and ``invalid`` for ``first_invalid``; ``cfg`` the tests)."""
    n_e, n_p = valid.shape[1], len(idx)
    n_pc = n_p * n_e

    def residuals(est):
        """(n, n_p * n_e) residual r in D-matrix column order (column p * n_e + e)."""
        out = np.empty((len(est), n_pc))
        for p in range(n_p):
            out[:, p * n_e:(p + 1) * n_e] = est[:, :, idx[p]] / nominal[p] - 1.0
        return out

    def mask(stat, kw, ok_cols):
        stat[:kw] = -np.inf
        if ok_cols is not None:
            stat[~ok_cols] = -np.inf
        return stat

    def col_valid(v):
        return None if not invalid else np.tile(v, n_p)

    peaks = {}
    # the paper's test: peaks of |r| at the stored rate (the exact boundary of its flags: |r| >
    # threshold held for persistence_s); its flags are the run's own evaluation
    r_full = residuals(estimates)
    with np.errstate(invalid="ignore"):
        stat = np.abs(r_full)
    stat[np.isnan(stat)] = -np.inf
    stat = mask(stat, k_warm, col_valid(valid))
    peaks["threshold"] = persisted_peaks(stat, n_on_thr, split)

    validg = valid[::d]
    okg = col_valid(validg)
    zg = residuals(estimates[::d]) / np.repeat(scale, n_e)
    zg[~np.isfinite(zg)] = 0.0
    if okg is not None:
        zg[~okg] = 0.0
    stats = {"cusum": cusum(zg, drift, dtg, kw),
             "glr": glr_mean_shift(zg, glr_w, dtg, kw),
             "nis": windowed_mean(nis, nis_w)[::d]}
    oks = {"cusum": okg, "glr": okg, "nis": None if not invalid else validg}
    flags = {}
    for name in ("cusum", "glr", "nis"):
        s = stats[name]
        s[np.isnan(s)] = -np.inf
        s = mask(s, kw, oks[name])
        peaks[name] = persisted_peaks(s, n_on[name], split_g)
        raw = s > cfg[name].threshold[None, :]
        flags[name] = np.stack([persist(raw[:, j], n_on[name], n_off[name])
                                for j in range(raw.shape[1])], axis=1)
    return peaks, flags
