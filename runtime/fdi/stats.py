"""The few distributions the residual tests need, from scipy.special (the functions scipy.stats
evaluates for them: the same numbers, without importing scipy.stats, which took 2-4 s of every
campaign worker's start on this project's machine), imported when first needed (a campaign's
workers receive their parsed detector settings and never need it).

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



def _special():
    from scipy import special
    return special


def chi2_logsf(x: float, df: int) -> float:
    """log P(X > x) for X ~ chi-square(df) (accurate far in the tail)."""
    _check_df(df)
    if not x > 0:
        return 0.0
    # scipy.stats' form: log(sf) above the median, log1p(-cdf) below it (accurate near 0)
    sp = _special()
    if x > 2.0 * float(sp.gammaincinv(df / 2.0, 0.5)):
        sf = float(sp.chdtrc(df, x))
        return math.log(sf) if sf > 0 else -math.inf
    return float(math.log1p(-sp.chdtr(df, x)))


def chi2_sf(x: float, df: int) -> float:
    """P(X > x) for X ~ chi-square(df)."""
    _check_df(df)
    return float(_special().chdtrc(df, x))


def chi2_isf(p: float, df: int) -> float:
    """The x with P(X > x) = p for X ~ chi-square(df): the threshold of false-alarm probability p."""
    if not 0 < p < 1:
        raise ValueError(f"p: expected a probability in (0, 1), got {p}")
    _check_df(df)
    return float(_special().chdtri(df, p))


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
    """Wilson score interval of a proportion k / n ((nan, nan) for n = 0), two-sided, without
    continuity correction: Newcombe's (1998) form, as ``scipy.stats.binomtest(k,
    n).proportion_ci(confidence, method="wilson")`` computes it (0 and 1 exactly at k = 0, n)."""
    if n == 0:
        return (math.nan, math.nan)
    k, n = int(k), int(n)
    p = k / n
    z = float(_special().ndtri(0.5 + 0.5 * confidence))
    denom = 2 * (n + z**2)
    center = (2 * n * p + z**2) / denom
    delta = z / denom * math.sqrt(4 * n * p * (1 - p) + z**2)
    return (0.0 if k == 0 else center - delta, 1.0 if k == n else center + delta)
