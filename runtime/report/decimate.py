"""Min/max decimation of long histories for the HTML report: which samples to keep.

A 0.5 s study at T = 10 us stores 50,001 samples per trace; a page draws a few thousand per
panel.  Keeping, in each of ``n_buckets`` consecutive buckets of samples, the smallest and the
largest finite value of every trace (and a missing one, so that a gap stays a gap) draws the
same envelope as the full trace at any zoom that shows a bucket in a pixel or less; inside a
window (around the fault and the first alarm) every sample is kept.
"""

from __future__ import annotations

import math

import numpy as np


def bucket_size(n: int, n_buckets: int) -> int:
    """Samples per bucket when ``n`` samples are cut into at most ``n_buckets`` buckets.

    Parameters
    ----------
    n : int
        Number of samples.
    n_buckets : int
        Largest number of buckets (>= 1).

    Returns
    -------
    int
        ``ceil(n / n_buckets)`` (at least 1): bucket ``b`` holds samples ``[b * s, (b + 1) * s)``.

    Examples
    --------
    >>> bucket_size(50_001, 500)
    101
    """
    if n_buckets < 1:
        raise ValueError(f"n_buckets: expected an integer >= 1, got {n_buckets}")
    return max(1, math.ceil(n / n_buckets))


def minmax_indices(values: np.ndarray, n_buckets: int,
                   keep: tuple[int, int] | None = None) -> np.ndarray:
    """The samples to keep of one or more traces: per bucket each trace's min, max and a gap.

    Parameters
    ----------
    values : (n,) or (n, m) ndarray
        The traces, time first (NaN: missing).
    n_buckets : int
        Largest number of buckets (:func:`bucket_size`).
    keep : (int, int), optional
        Sample range ``[a, b)`` kept whole (the full resolution around the fault).

    Returns
    -------
    (n_kept,) ndarray of int64
        Sorted, unique sample indices: the first and the last sample; in every bucket, for every
        trace, the first sample of its smallest and of its largest finite value and its first
        missing sample (if any); every sample of ``keep``.

    Notes
    -----
    Drawing the kept samples in order reproduces each bucket's range ``[min, max]`` of every
    trace exactly, and breaks the line in every bucket where a trace has a missing sample.

    Examples
    --------
    >>> minmax_indices(np.array([0.0, 3.0, 1.0, 2.0, np.nan, 5.0]), 2).tolist()
    [0, 1, 3, 4, 5]
    """
    v = np.asarray(values, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    n = v.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    s = bucket_size(n, n_buckets)
    n_b = math.ceil(n / s)
    pad = np.full((n_b * s, v.shape[1]), np.nan)
    pad[:n] = v
    cells = pad.reshape(n_b, s, v.shape[1])                      # (bucket, sample, trace)
    ok = np.isfinite(cells)
    base = (np.arange(n_b) * s)[:, None]
    picks = [np.array([0, n - 1])]
    has = ok.any(axis=1)                                         # (bucket, trace)
    lo = np.argmin(np.where(ok, cells, np.inf), axis=1) + base
    hi = np.argmax(np.where(ok, cells, -np.inf), axis=1) + base
    picks += [lo[has], hi[has]]
    real = (np.arange(n_b * s) < n).reshape(n_b, s)[:, :, None]  # not the padding
    gap = ~ok & real
    picks.append((np.argmax(gap, axis=1) + base)[gap.any(axis=1)])
    if keep is not None:
        a, b = max(0, int(keep[0])), min(n, int(keep[1]))
        picks.append(np.arange(a, max(a, b)))
    return np.unique(np.concatenate([p.ravel() for p in picks]).astype(np.int64))


def intervals(on: np.ndarray, t: np.ndarray) -> list[list[float]]:
    """The stretches where ``on`` is true, as half-open ``[start, end)`` times (lossless).

    Parameters
    ----------
    on : (n,) ndarray of bool
        The condition at each sample.
    t : (n,) ndarray
        The samples' times, s (increasing).

    Returns
    -------
    list of [float, float]
        One ``[t[i], t[j]]`` per run of true values from sample ``i`` up to the first false
        sample ``j`` after it; a run lasting to the end ends one sample period after the last
        sample (where the next one would be).  Sample ``k`` is in a stretch exactly when
        ``start <= t[k] < end``.

    Examples
    --------
    >>> intervals(np.array([0, 1, 1, 0, 1], bool), np.arange(5.0))
    [[1.0, 3.0], [4.0, 5.0]]
    """
    on = np.asarray(on, dtype=bool)
    t = np.asarray(t, dtype=float)
    if on.size == 0:
        return []
    n = len(on)
    after = float(t[-1]) + (float(t[-1]) - float(t[-2]) if n > 1 else 1.0)
    edges = np.append(t.astype(float), after)
    d = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [[float(edges[a]), float(edges[b])] for a, b in zip(starts, ends)]
