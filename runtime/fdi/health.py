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

import math

import numpy as np

from ehafdd.contract import samples


def dropout_samples(dropout_s: float, T: float) -> int:
    """Smallest run length L >= 1 of samples with ``L * T > dropout_s`` (the dropout report's
    ``gap > dropout_s`` on ``gap = longest * T``, in the same float64 arithmetic)."""
    L = max(1, int(math.floor(dropout_s / T)))
    while L * T <= dropout_s:
        L += 1
    while L > 1 and (L - 1) * T > dropout_s:
        L -= 1
    return L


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
        """Per channel: missing samples, the longest gap and whether it is a dropout.

        Parameters
        ----------
        dropout_s : float
            A gap longer than this (s) is a dropout.
        t0 : float
            Time of the first sample (s), added to the gap start.

        Returns
        -------
        dict
            ``{channel: {"missing_samples", "longest_gap_s", "gap_start_s" (None without a gap),
            "dropout"}}``.
        """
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
    w = samples(window_s, dt, 1)
    need = samples(duration_s, dt, 1)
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
    """Whether the bank's inputs excite the plant, in constant memory, carried across chunks.

    Parameters are identifiable only while the inputs excite the plant; with a constant command
    the estimates wander on noise.  A sample is *excited* where every input's variance over the
    last ``window`` samples (about: ``BLOCKS - 1`` complete blocks of ``window // BLOCKS``
    samples and the block being filled) exceeds its limit squared (default limit 5x the input
    sensor's noise), with at least ``window // 10`` samples seen.  Where it is not, the flags
    hold (:func:`runtime.fdi.compiled.gate_flags`), but those the filter still knows.

    The variance is combined from per-block sums about each block's first value (Chan et al.'s
    pairwise rule), so nothing grows with the window and no sum runs for ever: the state is a
    few dozen numbers per input (the exported C keeps the same, ``fdd.c``).  A missing input
    (non-finite) holds the last finite one, as the bank does.
    """

    BLOCKS = 16

    def __init__(self, limits: np.ndarray, window: int, warmup: int = 0):
        from .compiled import excitation_state
        self.limits = np.asarray(limits, dtype=float)
        self.window = max(2, int(window))
        self.block = max(1, self.window // self.BLOCKS)
        self.min_n = self.window // 10
        self.warmup = int(warmup)
        self.state = excitation_state(len(self.limits), self.BLOCKS)
        self.k = 0
        self.unexcited_samples = 0
        self.total = 0
        self.excited_after_warmup = 0      # every sample, not only the stored ones
        self.last = True                   # excitation at the last sample processed
        self.unexcited_since = None        # first sample of the unexcited stretch at the end

    def update(self, u: np.ndarray, k_stored: np.ndarray, compiled: bool = True) -> np.ndarray:
        """Excitation at the stored global sample indices ``k_stored`` that fall in this chunk
        (and at the chunk's last sample, for :attr:`last`).

        ``compiled``: evaluated in C (:func:`runtime.fdi.compiled.excitation_blocks`); False: the
        same arithmetic in Python, one sample at a time (the reference, for tests).
        """
        u = np.asarray(u, dtype=float)
        n = u.shape[0]
        pos = np.asarray(k_stored, dtype=np.int64) - self.k
        if compiled:
            from .compiled import excitation_blocks
            every, count = excitation_blocks(u, self.k, self.block, self.BLOCKS, self.min_n,
                                             np.square(self.limits), self.state,
                                             np.arange(n), self.warmup)
        else:
            every, count = self._reference(u)
        ok = every[pos] if len(pos) else np.zeros(0, dtype=bool)
        if n:
            off = np.flatnonzero(every)
            if off.size == 0:
                if self.unexcited_since is None:
                    self.unexcited_since = self.k
            else:
                last_on = int(off[-1])
                self.unexcited_since = self.k + last_on + 1 if last_on + 1 < n else None
            self.last = bool(every[-1])
        self.excited_after_warmup += count
        self.unexcited_samples += int(len(ok) - np.count_nonzero(ok))
        self.total += len(ok)
        self.k += n
        return ok

    def _reference(self, u: np.ndarray) -> tuple[np.ndarray, int]:
        """:meth:`update`'s arithmetic in plain Python (the spec of ``ehafdd_excitation_blocks``)."""
        from .compiled import EXC_HEAD
        cap = self.BLOCKS - 1
        lim2 = np.square(self.limits)
        out = np.zeros(u.shape[0], dtype=bool)
        count = 0
        for i in range(u.shape[0]):
            every = True
            for j in range(u.shape[1]):
                st = self.state[j]
                v = float(u[i, j])
                if math.isfinite(v):
                    st[9] = v
                else:
                    v = float(st[9])
                if st[0] == 0.0:
                    st[1], st[2], st[3] = v, 0.0, 0.0
                d = v - st[1]
                st[2] += d
                st[3] += d * d
                st[0] += 1.0
                nb = st[0]
                mean_b = st[1] + st[2] / nb
                m2_b = st[3] - st[2] * st[2] / nb
                if st[4] == 0.0:
                    tot, m2 = nb, m2_b
                else:
                    delta = mean_b - st[5]
                    tot = st[4] + nb
                    m2 = st[6] + m2_b + delta * delta * (st[4] * nb / tot)
                if not (tot >= self.min_n and m2 / tot > lim2[j]):
                    every = False
                if nb == self.block:
                    head, cnt = int(st[8]), int(st[7])
                    if cnt == cap:
                        slot, head = head, (head + 1) % cap
                    else:
                        slot, cnt = (head + cnt) % cap, cnt + 1
                    st[EXC_HEAD + 3 * slot:EXC_HEAD + 3 * slot + 3] = (nb, mean_b, m2_b)
                    st[7], st[8] = cnt, head
                    st[4] = st[5] = st[6] = 0.0
                    for b in range(cnt):
                        o = EXC_HEAD + 3 * ((head + b) % cap)
                        bn, bm, bm2 = st[o], st[o + 1], st[o + 2]
                        if st[4] == 0.0:
                            st[4], st[5], st[6] = bn, bm, bm2
                        else:
                            na = st[4]
                            tn = na + bn
                            delta = bm - st[5]
                            st[5] = st[5] + delta * (bn / tn)
                            st[6] = st[6] + bm2 + delta * delta * (na * bn / tn)
                            st[4] = tn
                    st[0] = 0.0
            out[i] = every
            if every and self.k + i >= self.warmup:
                count += 1
        return out, count

    def fraction_unexcited(self) -> float:
        """Fraction of the samples seen so far that were not excited (0 before any sample)."""
        return self.unexcited_samples / self.total if self.total else 0.0


def sanitize(block: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One rule for a bad sample: a value that is not finite or lies outside its channel's
    declared range ``[lo, hi]`` is a missing sample (NaN).

    Parameters
    ----------
    block : (n, n_channels) samples, SI
    lo, hi : (n_channels,) the declared ranges (``-inf``/``inf`` where none is declared)

    Returns
    -------
    clean : (n, n_channels) the samples with every bad value NaN (``block`` itself when none is)
    rejected : (n_channels,) int, bad values that were not NaN already (infinite, out of range)

    Examples
    --------
    >>> c, r = sanitize(np.array([[1.0, np.inf], [np.nan, 5.0]]), np.array([0.0, 0.0]),
    ...                 np.array([2.0, 4.0]))
    >>> c.tolist(), r.tolist()
    ([[1.0, nan], [nan, nan]], [0, 2])
    """
    block = np.asarray(block, dtype=float)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(block) & (block >= lo) & (block <= hi)
    if good.all():
        return block, np.zeros(block.shape[1], dtype=np.int64)
    rejected = np.count_nonzero(~good & ~np.isnan(block), axis=0).astype(np.int64)
    return np.where(good, block, np.nan), rejected


NOISE_FACTOR = 10.0   # a channel is noisy when its sample-to-sample noise exceeds 10x its declared


def noise_limit(sigma: float, factor: float = NOISE_FACTOR) -> float:
    """The mean square difference of consecutive samples above which a channel of declared
    noise ``sigma`` is noisy: ``2 (factor sigma)^2`` (``inf`` without a declared noise)."""
    return 2.0 * (factor * float(sigma)) ** 2 if sigma > 0 else math.inf


def channel_range(channel: dict) -> tuple[float, float]:
    """The declared plausible range ``[lo, hi]`` of a manifest input or measurement (SI);
    absent or null (or a null bound) is unbounded."""
    rng = channel.get("range")
    if rng is None:
        return -math.inf, math.inf
    lo, hi = rng
    return (-math.inf if lo is None else float(lo)), (math.inf if hi is None else float(hi))


class NoiseTracker:
    """Per channel, whether the last complete block of ``block`` samples was far noisier than
    the sensor's declared noise: the mean square of the differences between consecutive
    (present) samples above ``2 (factor sigma)^2`` (white noise of std sigma gives ``2 sigma^2``;
    the actuator's own motion adds next to nothing between two samples), with at least half of
    the block's differences present.  Blocks start at multiples of ``block`` of the samples it
    is given (a recording's own samples).

    It is evidence beside the flags, like :class:`StuckTracker`: a channel turned to noise
    makes every estimator that uses it wander, and no fault can be read from it.  A channel
    without a declared noise is never noisy.  The exported C keeps the same state.
    """

    def __init__(self, names: list[str], sigma, block: int, factor: float = NOISE_FACTOR):
        self.names = list(names)
        self.limit = np.array([noise_limit(s, factor) for s in np.asarray(sigma, dtype=float)])
        self.block = max(2, int(block))
        # per channel: last value, sum and count of this block, noisy, level of the last one
        self.state = np.zeros((len(names), 5))
        self.state[:, 0] = np.nan
        self.state[:, 4] = np.nan
        self.pos = 0                           # samples of the current block so far

    @property
    def noisy(self) -> np.ndarray:
        """Per channel: the last complete block was far noisier than the sensor declares."""
        return self.state[:, 3] != 0.0

    @property
    def level(self) -> np.ndarray:
        """Noise estimate of the last complete block (rms difference / sqrt(2)), SI."""
        return self.state[:, 4]

    def update(self, y: np.ndarray, compiled: bool = True) -> None:
        """A chunk ``y`` (n, n_channels).  ``compiled``: in C
        (:func:`runtime.fdi.compiled.noise_blocks`); False: the same arithmetic with numpy,
        block by block (the reference)."""
        y = np.asarray(y, dtype=float)
        if compiled:
            from .compiled import noise_blocks
            self.pos = noise_blocks(y, self.block, self.limit, self.state, self.pos)
            return
        n = y.shape[0]
        if n == 0:
            return
        st = self.state
        prev = np.vstack([st[None, :, 0], y[:-1]])
        with np.errstate(invalid="ignore", over="ignore"):
            d2 = (y - prev) ** 2                           # NaN where either is missing
        ok = np.isfinite(d2)
        d2 = np.where(ok, d2, 0.0)
        a = 0
        for e in range(self.block - 1 - self.pos, n, self.block):   # the blocks ending here
            self._add(d2[a:e + 1], ok[a:e + 1])
            enough = st[:, 2] >= self.block // 2
            with np.errstate(invalid="ignore", divide="ignore"):
                ms = np.where(st[:, 2] > 0, st[:, 1] / np.maximum(st[:, 2], 1), 0.0)
            st[:, 3] = enough & (ms > self.limit)
            st[:, 4] = np.where(enough, np.sqrt(ms / 2.0), np.nan)
            st[:, 1:3] = 0.0
            a = e + 1
        self._add(d2[a:], ok[a:])
        self.pos = (self.pos + n) % self.block
        st[:, 0] = y[-1]

    def _add(self, d2, ok) -> None:
        if len(d2):          # summed in sample order from the carried sum, as the C does
            self.state[:, 1] = np.cumsum(np.vstack([self.state[None, :, 1], d2]), axis=0)[-1]
            self.state[:, 2] += ok.sum(axis=0)

    def report(self, sigma) -> dict:
        """Per channel: ``noisy`` (the last complete block) and ``noise_level`` (its noise
        estimate, SI) with ``noise_ratio`` to the declared noise."""
        sig = np.asarray(sigma, dtype=float)
        out = {}
        for j, name in enumerate(self.names):
            lvl = float(self.level[j]) if np.isfinite(self.level[j]) else None
            out[name] = {"noisy": bool(self.noisy[j]), "noise_level": lvl,
                         "noise_ratio": (lvl / float(sig[j])) if lvl is not None and sig[j] > 0
                         else None}
        return out


class StuckTracker:
    """Per channel, the run of samples with exactly the same finite value (a missing sample ends
    it), carried across chunks.  A channel is *stuck* while that run has lasted ``n_stuck``
    samples or more: a sensor that has lost its signal (reads 0) or freezes.  It is evidence
    beside the flags, used only where the flags cannot tell faults apart.
    """

    def __init__(self, names: list[str], n_stuck: int):
        self.names = list(names)
        self.n_stuck = max(1, int(n_stuck))
        n = len(names)
        self.value = np.full(n, np.nan)
        self.run = np.zeros(n, dtype=np.int64)
        self.k = 0

    def update(self, *blocks: np.ndarray) -> None:
        """A chunk: ``y`` (n, n_channels), or several (n, n_j) blocks whose columns are the
        channels in order (as :meth:`DropoutTracker.update`)."""
        y = np.column_stack(blocks) if len(blocks) > 1 else np.asarray(blocks[0])
        n = y.shape[0]
        if n == 0:
            return
        for j in range(y.shape[1]):
            col = y[:, j]
            same = np.empty(n, dtype=bool)
            same[0] = col[0] == self.value[j]          # False for NaN
            same[1:] = col[1:] == col[:-1]
            breaks = np.flatnonzero(~same)
            if breaks.size == 0:                       # the whole chunk continues the run
                self.run[j] += n
            else:                                      # a run starts at the last break
                last = int(breaks[-1])
                self.run[j] = n - last if np.isfinite(col[last]) else 0
            self.value[j] = col[-1]
        self.k += n

    def report(self, T: float, t0: float = 0.0) -> dict:
        """Per channel: ``stuck`` (at the end), ``stuck_value`` and ``stuck_since_s``."""
        out = {}
        for j, name in enumerate(self.names):
            on = bool(self.run[j] >= self.n_stuck)
            out[name] = {"stuck": on, "stuck_value": float(self.value[j]) if on else None,
                         "stuck_since_s": (t0 + (self.k - self.run[j]) * T) if on else None}
        return out
