"""Filter and sensor health beside the flags: sensor dropouts and innovation consistency.

* A **dropout** is a run of missing (NaN) samples of a measurement.  Missing samples skip that
  channel's update (the prediction continues); a gap longer than ``dropout_s`` is itself reported
  as a fault of the sensor that produces the channel.
* An estimator is **inconsistent** when its normalised innovation squared (NIS), averaged over
  ``nis_window_s``, stays above ``nis_factor`` times its expected value (the number of
  measurements) for longer than ``nis_duration_s``.  That is what a failed sensor does to the
  estimators that use it, so it is reported, not used to invalidate flags; numerical divergence
  (non-finite values, covariance not positive definite) does invalidate them.
"""

from __future__ import annotations

import numpy as np


class DropoutTracker:
    """Longest run of NaN samples per channel, carried across chunks."""

    def __init__(self, names: list[str], T: float):
        self.names = list(names)
        self.T = T
        n = len(names)
        self.run = np.zeros(n, dtype=np.int64)         # current run length at the chunk end
        self.run_start = np.zeros(n, dtype=np.int64)
        self.longest = np.zeros(n, dtype=np.int64)
        self.longest_start = np.full(n, -1, dtype=np.int64)
        self.missing = np.zeros(n, dtype=np.int64)
        self.k = 0

    def update(self, *blocks: np.ndarray) -> None:
        """Account for a chunk of samples: ``y`` (n, n_channels), or several (n, n_j) blocks
        whose columns are the channels in order (the inputs, then the measurements)."""
        n = blocks[0].shape[0]
        j = 0
        for y in blocks:
            # a NaN anywhere makes the minimum NaN: one vectorised pass finds a block without
            nan = np.isnan(y) if y.size and np.isnan(np.min(y)) else None
            for jj in range(y.shape[1]):
                col = None if nan is None else nan[:, jj]
                if col is not None and col.any():
                    self._column(j, col, n)
                else:
                    self.run[j] = 0
                j += 1
        self.k += n

    def _column(self, j: int, col: np.ndarray, n: int) -> None:
        self.missing[j] += int(col.sum())
        edges = np.diff(np.concatenate([[0], col.astype(np.int8), [0]]))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        lengths = ends - starts
        abs_starts = starts + self.k
        if starts[0] == 0 and self.run[j] > 0:      # continues the previous chunk's run
            lengths[0] += self.run[j]
            abs_starts[0] = self.run_start[j]
        i = int(np.argmax(lengths))
        if lengths[i] > self.longest[j]:
            self.longest[j] = lengths[i]
            self.longest_start[j] = abs_starts[i]
        if ends[-1] == n:
            self.run[j], self.run_start[j] = lengths[-1], abs_starts[-1]
        else:
            self.run[j] = 0

    def report(self, dropout_s: float, t0: float = 0.0) -> dict:
        out = {}
        for j, name in enumerate(self.names):
            gap = float(self.longest[j] * self.T)
            out[name] = {"missing_samples": int(self.missing[j]), "longest_gap_s": gap,
                         "gap_start_s": (t0 + float(self.longest_start[j] * self.T))
                         if self.longest[j] else None,
                         "dropout": bool(self.longest[j] > 0 and gap > dropout_s)}
        return out


MIN_UPDATES = 3   # a window's mean NIS needs at least this many updates


def innovation_consistency(t: np.ndarray, nis: np.ndarray, n_meas: list[int], window_s: float,
                           factor: float, duration_s: float) -> list[dict]:
    """Per estimator: whether the windowed mean NIS stayed above ``factor * n_meas`` too long.

    Parameters
    ----------
    t : (n_t,) stored sample times (uniform)
    nis : (n_t, n_est) NIS at the stored samples (NaN where no update)

    The windowed mean is over the updates in the window (at least ``MIN_UPDATES``), so a
    recording sampled slower than T (NaN between its samples) is judged like one at T.
    """
    out = []
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    w = max(1, int(round(window_s / dt)))
    need = max(1, int(round(duration_s / dt)))
    for e in range(nis.shape[1]):
        finite = np.isfinite(nis[:, e])
        x = np.where(finite, nis[:, e], 0.0)
        c = np.concatenate([[0.0], np.cumsum(x)])
        cn = np.concatenate([[0], np.cumsum(finite)])
        if len(x) >= w:
            count = cn[w:] - cn[:-w]
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.where(count >= min(MIN_UPDATES, w), (c[w:] - c[:-w]) / count, 0.0)
        else:
            mean = np.array([])
        high = mean > factor * n_meas[e]
        since = None
        if high.any():
            edges = np.diff(np.concatenate([[0], high.astype(np.int8), [0]]))
            starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            long = np.flatnonzero(ends - starts >= need)
            if long.size:
                since = float(t[starts[long[0]] + w - 1])
        out.append({"inconsistent": since is not None, "since_s": since})
    return out


class ExcitationMonitor:
    """Rolling standard deviation of the bank's inputs over ``window_s``, carried across chunks.

    Parameters are identifiable only while the inputs excite the plant; with a constant command
    the estimates wander on noise.  ``excited(k)`` is True where every input's rolling std exceeds
    its limit (default 5x the input sensor's noise), and flags are raised only there.
    """

    def __init__(self, limits: np.ndarray, window: int):
        self.limits = np.asarray(limits, dtype=float)
        self.window = max(2, int(window))
        self.tail = np.zeros((0, len(self.limits)))
        self.k = 0
        self.unexcited_samples = 0
        self.total = 0

    def update(self, u: np.ndarray, k_stored: np.ndarray, compiled: bool = True) -> np.ndarray:
        """Excitation at the stored global sample indices ``k_stored`` that fall in this chunk.

        ``compiled``: evaluated in C (:func:`runtime.fdi.compiled.excitation`, the same
        arithmetic); False: with numpy (the reference).
        """
        if compiled:
            from .compiled import excitation
            full = np.concatenate([self.tail, np.asarray(u, dtype=float)])
            pos = np.asarray(k_stored, dtype=np.int64) - (self.k - len(self.tail))
            ok = excitation(full, pos, self.window, self.limits)   # full: nan_to_num in place
            self.unexcited_samples += int(len(ok) - np.count_nonzero(ok))
            self.total += len(ok)
            self.tail = full[-(self.window - 1):]
            self.k += u.shape[0]
            return ok
        u = np.nan_to_num(np.asarray(u, dtype=float))
        full = np.concatenate([self.tail, u])
        off = self.k - len(self.tail)                      # global index of full[0]
        c1 = np.concatenate([np.zeros((1, u.shape[1])), np.cumsum(full, axis=0)])
        c2 = np.concatenate([np.zeros((1, u.shape[1])), np.cumsum(full ** 2, axis=0)])
        idx = np.asarray(k_stored, dtype=np.int64) - off    # position in full
        lo = np.maximum(idx + 1 - self.window, 0)
        n = (idx + 1 - lo)[:, None]
        mean = (c1[idx + 1] - c1[lo]) / n
        var = np.maximum((c2[idx + 1] - c2[lo]) / n - mean ** 2, 0.0)
        ok = np.all(np.sqrt(var) > self.limits, axis=1) & (n[:, 0] >= self.window // 10)
        self.unexcited_samples += int((~ok).sum())
        self.total += len(ok)
        self.tail = full[-(self.window - 1):]
        self.k += u.shape[0]
        return ok

    def fraction_unexcited(self) -> float:
        return self.unexcited_samples / self.total if self.total else 0.0
