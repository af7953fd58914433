"""Threshold design: pick a flag's threshold for a target false-alarm rate from fault-free runs.

:func:`design_threshold` does it for one flag (empirical quantile, or an exponential tail fitted
to the peaks above a high quantile when the target is below what the data resolve);
:func:`design_detectors` for every column of every test; :func:`nominal_nis_threshold` is the
chi-square threshold of a consistent filter.
"""

from __future__ import annotations

import math

import numpy as np

from .stats import chi2_isf, poisson_upper


def ceil_significant(x: float, digits: int = 4) -> float:
    """``x`` rounded up to ``digits`` significant digits, as a designed threshold is written (a
    value within 1e-9 of a step above it stays on that step; no float noise in the result).

    >>> ceil_significant(0.1040001, 3), ceil_significant(0.104, 3), ceil_significant(2.0e-5, 2)
    (0.105, 0.104, 2e-05)
    """
    if not x > 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - (digits - 1)
    return float(f"{math.ceil(x / 10.0 ** e - 1e-9) * 10.0 ** e:.{digits}g}")


#: Excesses a generalized Pareto shape needs before :func:`design_threshold` trusts it.
MIN_PARETO = 50


def nominal_nis_threshold(df: int, window: int, period_s: float, false_alarms_per_hour: float,
                          n_tests: int = 1) -> float:
    """Windowed-mean NIS threshold of a consistent filter for a false-alarm rate per hour.

    Notes
    -----
    For a consistent filter the sum of ``window`` NIS values is chi-square with ``df * window``
    degrees of freedom; the test, evaluated every ``period_s``, is given the per-evaluation false
    alarm probability ``rate * period_s / 3600 / n_tests``.  A filter run with an inflated R (E3)
    has a smaller NIS, so this threshold is conservative for it: design it from data instead.
    """
    p = min(0.5, false_alarms_per_hour * period_s / 3600.0 / n_tests)
    return chi2_isf(p, df * window) / window


def exceedances(peaks, h: float) -> int:
    """Number of stretches whose persisted peak exceeds ``h`` (None = no complete window)."""
    return sum(1 for p in peaks if p is not None and p > h)


def tail_fit(peaks, hours: float, tail: float = 0.1, min_tail: int = 5,
             pareto: bool = False) -> dict | None:
    """Peaks-over-threshold fit with an exponential tail: ``rate(h) = n_u / hours exp(-(h - u) /
    mean_excess)`` above ``u``, the ``k``-th largest peak (``k`` = ``tail`` of them, at least
    ``min_tail``).  None when fewer than ``min_tail`` peaks stand out above ``u``.

    ``pareto`` also fits a generalized Pareto distribution to the same excesses (maximum
    likelihood, ``scipy.stats.genpareto``): ``xi`` (shape; > 0 a tail heavier than
    exponential) and ``sigma`` (scale) in the result."""
    vals = np.sort(np.array([p for p in peaks if p is not None], dtype=float))[::-1]
    n = len(vals)
    if n < 2 or hours <= 0:
        return None
    k = min(n - 1, max(min_tail, int(math.ceil(tail * n))))
    u = float(vals[k])
    exc = vals[:k][vals[:k] > u] - u
    if exc.size < min_tail or not float(exc.mean()) > 0:
        return None
    fit = {"u": u, "mean_excess": float(exc.mean()), "n_u": int(exc.size), "hours": hours}
    if pareto:
        from scipy.stats import genpareto
        xi, _, sigma = genpareto.fit(exc, floc=0.0)
        fit.update(xi=float(xi), sigma=float(sigma))
    return fit


def sorted_peaks(peaks) -> np.ndarray:
    """The complete windows' peaks, ascending: what :func:`predicted_rate` counts in."""
    return np.sort(np.array([p for p in peaks if p is not None], dtype=float))


def predicted_rate(peaks, hours: float, fit: dict | None, h: float) -> float:
    """False alarms per hour of a flag at threshold ``h``: empirical up to the fitted tail's
    start, the tail model above it (no better than the data allow: never below zero events).
    ``peaks`` may be :func:`sorted_peaks` of them (an ROC sweep counts in them many times)."""
    if isinstance(peaks, np.ndarray):
        count = int(peaks.size - np.searchsorted(peaks, h, side="right"))
    else:
        count = exceedances(peaks, h)
    if fit is None or h <= fit["u"]:
        return count / hours
    return fit["n_u"] / hours * math.exp(-(h - fit["u"]) / fit["mean_excess"])


def design_threshold(peaks, hours: float, target_per_hour: float, fallback: float = 0.0,
                     tail: float = 0.1, min_tail: int = 5, heavy_tails: bool = False) -> dict:
    """Pick the threshold of one flag for a target false-alarm rate from fault-free stretches.

    Parameters
    ----------
    peaks : sequence of float or None
        Per fault-free stretch, the persisted peak of the statistic (None: too short).
    hours : float
        Their total duration, hours.
    target_per_hour : float
        False alarms per hour allowed for this flag.
    fallback : float
        The threshold kept (if above every peak) when the tail cannot be fitted.
    tail, min_tail
        See :func:`tail_fit`.
    heavy_tails : bool
        Where the target is extrapolated, also fit a generalized Pareto tail and take the larger
        of the two thresholds when the data show a tail heavier than exponential (``xi > 0``,
        from at least ``MIN_PARETO`` excesses: fewer do not pin the shape down; method
        ``tail_pareto``): an exponential fitted to the top tenth of the peaks then
        underestimates the rare large ones (``ehafdd design``).

    Returns
    -------
    dict
        ``threshold`` and ``method``: ``empirical`` when the target is within what the data
        resolve (at least one exceedance allowed in ``hours``); ``tail`` when it is extrapolated
        with :func:`tail_fit`; ``insufficient`` when no tail can be fitted (fewer than
        ``min_tail`` stretches show activity; then the larger of ``fallback`` and the largest
        peak).  Also the empirical rate at the threshold, its 95 % upper bound and the fit.

    Notes
    -----
    ``N`` stretches totalling ``H`` hours resolve rates down to about ``1 / H``; a lower target
    can only be met by extrapolating the tail of the peak distribution, which ``method`` says.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> d = design_threshold(list(rng.exponential(1.0, 4000)), 4000.0, 0.01)
    >>> d["method"], abs(d["threshold"] - math.log(100)) < 0.15    # exp(-h) = 0.01: h = 4.6
    ('empirical', True)
    """
    vals = sorted((float(p) for p in peaks if p is not None), reverse=True)
    n = len(vals)
    if n == 0 or hours <= 0:
        raise ValueError("design_threshold: no fault-free stretch to design from")
    allowed = target_per_hour * hours                 # exceedances the target allows here
    fit = tail_fit(vals, hours, tail, min_tail, pareto=heavy_tails)
    if allowed >= 1.0:
        h = vals[min(int(math.floor(allowed)), n - 1)]
        method = "empirical"
    elif fit is None:
        h = max(vals[0], fallback)
        method = "insufficient"
    else:
        ratio = fit["n_u"] / hours / target_per_hour
        h = max(fit["u"] + fit["mean_excess"] * math.log(ratio), vals[0])
        method = "tail"
        if heavy_tails and fit["n_u"] >= MIN_PARETO and fit["xi"] > 1e-6:
            h_gpd = fit["u"] + fit["sigma"] / fit["xi"] * (ratio ** fit["xi"] - 1.0)
            if h_gpd > h:
                h, method = h_gpd, "tail_pareto"
    count = exceedances(vals, h)
    return {"threshold": h, "method": method, "stretches": n, "hours": hours,
            "empirical_per_hour": count / hours, "upper95_per_hour": poisson_upper(count, hours),
            "fit": fit}


def design_detectors(columns: dict[str, tuple[str, ...]], peaks: dict[str, list[list]],
                     hours: float, target_per_hour: float,
                     current: dict[str, np.ndarray] | None = None) -> dict:
    """Design every test's per-column thresholds; a test's rate is shared equally by its columns.

    ``peaks[test]`` lists, per fault-free stretch, the per-column persisted peaks; ``current``
    the thresholds in use (the fallback where the data cannot support a design, and where the
    predicted rate ``predicted_per_hour_in_use`` is evaluated).  A column without any peak (every
    stretch shorter than the test's persistence or window) keeps its threshold, method
    ``no_data``.
    """
    out = {}
    for test, cols in columns.items():
        per = target_per_hour / len(cols)
        out[test] = {}
        for j, c in enumerate(cols):
            pk = [p[j] for p in peaks[test]]
            fb = float(current[test][j]) if current else 0.0
            if all(p is None for p in pk) or hours <= 0:     # nothing to design from: keep
                out[test][c] = {"threshold": fb, "method": "no_data", "stretches": 0,
                                "hours": hours, "empirical_per_hour": None,
                                "upper95_per_hour": None, "fit": None,
                                "predicted_per_hour_in_use": None}
                continue
            d = design_threshold(pk, hours, per, fb)
            if current:
                d["predicted_per_hour_in_use"] = predicted_rate(pk, hours, d["fit"], fb)
            out[test][c] = d
    return out
