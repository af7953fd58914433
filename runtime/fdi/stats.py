"""The few distributions the residual tests need, from scipy.stats.

Examples
--------
>>> round(chi2_sf(4.0, 2), 12) == round(math.exp(-2.0), 12)     # df 2: the tail is exp(-x/2)
True
>>> round(chi2_isf(math.exp(-5.0), 2), 9)
10.0
>>> round(poisson_upper(0, 1.0), 3)                               # the "rule of three"
2.996
>>> [round(v, 4) for v in wilson_interval(5, 10)]
[0.2366, 0.7634]
"""

from __future__ import annotations

import math


def _stats():
    """scipy.stats, imported when first needed (seconds of CPU: a campaign's workers, which
    receive their parsed detector settings, never need it)."""
    from scipy import stats
    return stats


def chi2_logsf(x: float, df: int) -> float:
    """log P(X > x) for X ~ chi-square(df) (accurate far in the tail)."""
    _check_df(df)
    return float(_stats().chi2.logsf(x, df)) if x > 0 else 0.0


def chi2_sf(x: float, df: int) -> float:
    """P(X > x) for X ~ chi-square(df)."""
    _check_df(df)
    return float(_stats().chi2.sf(x, df))


def chi2_isf(p: float, df: int) -> float:
    """The x with P(X > x) = p for X ~ chi-square(df): the threshold of false-alarm probability p."""
    if not 0 < p < 1:
        raise ValueError(f"p: expected a probability in (0, 1), got {p}")
    _check_df(df)
    return float(_stats().chi2.isf(p, df))


def _check_df(df) -> None:
    if isinstance(df, bool) or not isinstance(df, int) and not hasattr(df, "__index__") or df < 1:
        raise ValueError(f"df: expected a positive integer, got {df}")


def poisson_upper(count: int, exposure: float, confidence: float = 0.95) -> float:
    """One-sided upper confidence bound of a Poisson rate from ``count`` events in ``exposure``.

    The exact (Garwood) bound ``chi2_isf(1 - confidence, 2 (count + 1)) / 2 / exposure``; for no
    event at 95 % that is the "rule of three", 2.996 / exposure.
    """
    if exposure <= 0:
        return math.inf
    return chi2_isf(1.0 - confidence, 2 * (int(count) + 1)) / 2.0 / exposure


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n ((nan, nan) for n = 0)."""
    if n == 0:
        return (math.nan, math.nan)
    ci = _stats().binomtest(int(k), int(n)).proportion_ci(confidence, method="wilson")
    return (float(ci.low), float(ci.high))
