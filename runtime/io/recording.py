"""Recordings: the bank's inputs and measurements over time, sampled at the model's period T or
an integer multiple of it.  The shipped format is CSV with a header naming ``t`` (s) and the
bank's input and measurement columns (for the EHA ``t, i_c, x, pm`` in A, m, Pa); MAT, Parquet,
HDF5, TDMS, MDF files and pandas DataFrames are read into the same channels by
:mod:`runtime.io.formats` and validated here alike.

``study`` writes its simulated recording in this format so it can be replayed by ``diagnose``.
Values are written with 17 significant digits, so a replay sees exactly what the study's bank saw.

A test stand's recording may name its columns otherwise and write other units (a column map,
:mod:`runtime.io.columns`), sample slower than T (any integer multiple of T up to
``MAX_PERIOD_S``), and carry jitter and gaps in its time stamps.  :func:`read_recording` places
every sample on the grid ``t0 + i P`` (``P`` fitted to the time stamps; jitter up to
``JITTER_TOLERANCE`` of ``P`` tolerated), fills a gap shorter than ``max_gap_s`` with missing
samples (NaN rows) and refuses anything else naming the line.  :func:`to_model_rate` turns the
recorded rows into rows at T for the bank: measurements at the recorded samples and NaN between
(the bank predicts through them), inputs interpolated linearly between recorded samples.
"""

from __future__ import annotations

import ctypes
import functools
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from .columns import resolve_columns

PERIOD_TOLERANCE = 1e-3   # relative deviation of the recording's period from a multiple of T
JITTER_TOLERANCE = 0.01   # a time stamp may lie this fraction of the period off its grid point
MAX_PERIOD_S = 1e-3      # slowest accepted sampling: 1 kHz (100 T at the paper's T = 10 us), or
                          # the bank's own T when it was generated for a longer period; see the docs


def max_ratio(T: float) -> int:
    """The most model steps T a recorded sample may span: ``MAX_PERIOD_S / T``, at least 1."""
    return max(1, int(round(MAX_PERIOD_S / T)))


@functools.lru_cache(maxsize=1)
def _formatter():
    """The runtime's C CSV formatter (compiled and cached like the generated code)."""
    from ..contract.build import build_library
    lib = ctypes.CDLL(str(build_library("ehafdd_csvfmt", Path(__file__).parent / "native",
                                        ["csvfmt.c"])))
    fn = lib.ehafdd_format_csv
    fn.restype = ctypes.c_long
    fn.argtypes = [ctypes.c_long, ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_long,
                   ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
    return fn


class RecordingWriter:
    """Streams a recording to a temporary file chunk by chunk; ``close()`` renames it into place.

    Parameters
    ----------
    path : output CSV path
    columns : column names after ``t``
    T : sample period, s (the time column is ``k * T``)
    """

    ROWS = 100_000

    def __init__(self, path: str | Path, columns: list[str], T: float):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.",
                                         suffix=".tmp")
        from .atomic import umask_mode
        os.chmod(self._tmp, umask_mode())
        self._fh = os.fdopen(fd, "wb")
        self._fh.write((",".join(["t", *columns]) + "\n").encode())
        self._ncol = len(columns)
        self._T = T
        self._k = 0

    def write(self, data: np.ndarray) -> None:
        """Append the rows of ``data`` (n, n_columns), SI; the time column continues from the last
        row."""
        data = np.ascontiguousarray(data, dtype=float)
        fmt = _formatter()
        for a in range(0, data.shape[0], self.ROWS):
            block = data[a:a + self.ROWS]
            cap = 26 * (self._ncol + 1) * block.shape[0] + 64
            buf = np.empty(cap, dtype=np.uint8)
            got = fmt(block.shape[0], self._ncol, 0.0, self._T, self._k, block.ctypes.data,
                      buf.ctypes.data, cap)
            if got < 0:
                raise RuntimeError("internal: CSV buffer too small")
            self._fh.write(memoryview(buf)[:got])
            self._k += block.shape[0]

    def close(self) -> Path:
        """Flush, fsync and rename the recording into place. Returns its path."""
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Discard the recording: close and remove the temporary file (the path is left as it
        was)."""
        self._fh.close()
        if os.path.exists(self._tmp):
            os.unlink(self._tmp)


@dataclass(frozen=True)
class Recording:
    """A validated recording, on its own sample grid.

    ``t`` (n,) is the grid time of every row (``t0 + i * period``), ``data`` (n, n_signals) the
    signals in SI in the order asked for, NaN where a sample is missing (in the file, or a row
    added for a gap in the time stamps).  ``ratio`` = period / T.
    """

    path: str
    t: np.ndarray
    data: np.ndarray
    period: float
    ratio: int
    columns: dict = field(default_factory=dict)       # signal -> ColumnSpec
    ignored: tuple[str, ...] = ()
    gaps: tuple[dict, ...] = ()                      # {"line" (CSV) or "sample", "t_s",
                                                     #  "missing_samples"}
    max_jitter: float = 0.0                          # largest |offset from the grid| / period
    format: str = "csv"                              # runtime.io.formats: csv, mat, parquet, ...
    time_base: str = "column"                        # where t came from (column, wf_increment,
                                                     # master channel, index)

    @property
    def filled(self) -> int:
        """Samples added as missing for gaps in the time stamps."""
        return sum(g["missing_samples"] for g in self.gaps)

    def info(self) -> dict:
        """What ``result.json`` says about the file (``recording_info``)."""
        return {"format": self.format, "time_base": self.time_base,
                "period_s": self.period, "rate_hz": 1.0 / self.period,
                "model_steps_per_sample": self.ratio, "samples": int(len(self.t)),
                "gap_filled_samples": self.filled, "gaps": list(self.gaps),
                "max_jitter_of_period": self.max_jitter,
                "columns": {s: c.as_json() for s, c in self.columns.items()},
                "ignored_columns": list(self.ignored)}


def read_recording(path, signals, T: float, column_map: dict | None = None,
                   max_gap_s: float | None = None) -> Recording:
    """Read and validate a recording.

    Parameters
    ----------
    path : str, Path or pandas.DataFrame
        The recording: a file in one of the formats of :mod:`runtime.io.formats` (chosen by
        its extension: ``.csv``, ``.mat``, ``.parquet``, ``.h5``/``.hdf5``, ``.tdms``,
        ``.mf4``/``.mdf``), or a DataFrame with the time as its index or as a column.
    signals : list of str or dict
        The bank's signals in the order wanted: names, or a dict name -> SI unit (needed to
        convert mapped units).
    T : float
        The model's sample period, s.
    column_map : dict, optional
        signal -> {column, unit} (:mod:`runtime.io.columns`); ``t`` may be mapped too.
    max_gap_s : float, optional
        A gap in the time stamps up to this long is filled with missing samples; a longer one
        is refused (None: any gap is refused).

    Returns
    -------
    Recording

    Notes
    -----
    NaN (or an empty field) marks a missing sample.  Values are read as they are: an infinite
    or absurd value is what a failing sensor writes, and the diagnosis takes it as a missing
    sample (:func:`runtime.fdi.health.sanitize`, by the channel's declared range).  The time is
    the file's own time base where it has one (TDMS waveform, MDF master channel, a DataFrame's
    index) unless the column map names the time's channel; every format then goes through the
    same grid, jitter and gap rules.

    Raises
    ------
    RecordingError
        Naming the file and the line (CSV) or sample: unreadable, unknown format, missing
        columns, text, non-finite or non-increasing time, a period that is not an integer
        multiple of T (or slower than ``MAX_PERIOD_S``, or slower than T when T is longer),
        jitter above ``JITTER_TOLERANCE`` of the period, a gap longer than ``max_gap_s``.
    """
    from .formats import read_channels
    path = path if hasattr(path, "columns") and not isinstance(path, (str, Path)) else Path(path)
    units = dict(signals) if isinstance(signals, dict) else {s: None for s in signals}
    names = list(units)
    spec = resolve_columns(column_map or {}, {"t": "s", **units}, f"{path}: column map"
                           if isinstance(path, Path) else "column map")
    need = [spec[s].column for s in ["t", *names]]
    ch = read_channels(path, need, spec["t"].column, "t" in (column_map or {}))
    src = ch.source
    csv = ch.kind == "csv"
    if csv and not ch.names:
        raise RecordingError(f"{src}: empty; expected a header line naming {','.join(need)}")
    wanted = need[1:] if ch.time is not None else need
    missing = [c for c in wanted if c not in ch.values and c not in ch.names]
    if missing:
        hint = ("; map columns with --columns MAP.toml or --column SIGNAL=COLUMN:UNIT"
                if column_map is None else "")
        if csv:
            raise RecordingError(f"{src}, line 1: missing column(s) {', '.join(missing)}; the "
                                 f"header must name {','.join(need)} (got "
                                 f"{','.join(ch.names)}){hint}")
        no_time = ("" if ch.time is not None or spec["t"].column not in missing else
                   " (the file has no time base of its own: give the time as a channel)")
        raise RecordingError(f"{src}: missing channel(s) {', '.join(missing)}; the recording "
                             f"must hold {', '.join(wanted)} (it holds "
                             f"{', '.join(ch.names) or 'none'}){no_time}{hint}")
    if len(set(ch.names)) != len(ch.names):
        raise RecordingError(f"{src}, line 1: duplicate column names in {','.join(ch.names)}")
    if ch.n == 0:
        raise RecordingError(f"{src}: no samples after the header" if csv else
                             f"{src}: no samples")
    if ch.time is not None:
        t = ch.time
    else:
        t = ch.values[spec["t"].column] * spec["t"].factor
    data = np.empty((ch.n, len(names)))
    for j, s in enumerate(names):
        np.multiply(ch.values[spec[s].column], spec[s].factor, out=data[:, j])
    grid, period, ratio, jitter = _sample_grid(ch, t, T)
    gaps, t_grid, data = _fill_gaps(ch, grid, t, data, period, max_gap_s)
    used = set(need)
    info = {s: spec[s] for s in ["t", *names]}
    return Recording(src, t_grid, data, period, ratio, info,
                     tuple(h for h in ch.names if h not in used), gaps, jitter,
                     ch.kind, ch.time_base if ch.time is not None else "column")


def _g(v: float) -> str:
    return f"{float(v):.6g}"


def _sample_grid(ch, t, T) -> tuple[np.ndarray, float, int, float]:
    """Grid index of every sample, the fitted period, its ratio to T, the largest jitter
    (``ch``: the file's :class:`~runtime.io.formats.Channels`, for the messages)."""
    path, where = ch.source, ch.where
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(f"{path}, {where(bad)}: t is missing or not finite")
    if t.size < 2:
        return np.zeros(t.size, dtype=np.int64), T, 1, 0.0
    dt = np.diff(t)
    if np.any(dt <= 0):
        bad = int(np.flatnonzero(dt <= 0)[0])
        raise RecordingError(f"{path}, {where(bad + 1)}: time stamps must increase strictly "
                             f"(t = {_g(t[bad + 1])} s after {_g(t[bad])} s); sort the file and "
                             "remove duplicates")
    typical = float(np.median(dt))
    ratio = int(round(typical / T))
    if typical < T * (1 - PERIOD_TOLERANCE):
        raise RecordingError(f"{path}: sample period {_g(typical)} s (median time step) is "
                             f"shorter than the bank's T = {_g(T)} s; decimate the recording to "
                             f"T or run the bank generated for the recording's period "
                             f"(sample period {_g(typical)} s)", field="sample_period")
    if ratio < 1 or abs(typical - ratio * T) > PERIOD_TOLERANCE * ratio * T:
        near = max(ratio, 1)
        raise RecordingError(f"{path}: sample period {_g(typical)} s (median time step) differs "
                             f"from the model's T = {_g(T)} s and is not an integer multiple of "
                             f"it (nearest: {near} x T = {_g(near * T)} s); resample the "
                             "recording to a multiple of T")
    if ratio > max_ratio(T):
        most = max_ratio(T)
        raise RecordingError(f"{path}: sample period {_g(typical)} s is {ratio} x the model's "
                             f"T = {_g(T)} s; the bank accepts recordings down to {most} x T "
                             f"({_g(1 / (most * T))} Hz): record faster")
    # the grid: index from the typical step, then the period fitted to all time stamps (a
    # clock a few hundred ppm off its nominal rate is a constant scale, not jitter)
    idx = np.rint((t - t[0]) / typical).astype(np.int64)
    period, start = float(typical), 0.0
    if idx[-1] > 0:
        period, start = (float(v) for v in np.polyfit(idx.astype(float), t - t[0], 1))
        idx = np.rint((t - t[0] - start) / period).astype(np.int64)
        idx -= idx[0]
    if abs(period - ratio * T) > PERIOD_TOLERANCE * ratio * T:
        raise RecordingError(f"{path}: the time stamps advance {_g(period)} s per sample on "
                             f"average, not {ratio} x T = {_g(ratio * T)} s; resample the "
                             "recording to a multiple of T")
    off = (t - t[0] - start) - idx * period
    worst = int(np.argmax(np.abs(off)))
    jitter = float(abs(off[worst]) / period)
    if jitter > JITTER_TOLERANCE or np.any(np.diff(idx) < 1):
        raise RecordingError(f"{path}, {where(worst)}: t = {_g(t[worst])} s lies "
                             f"{100 * jitter:.3g} % of the sample period {_g(period)} s off "
                             f"the grid t0 + k * period; up to {100 * JITTER_TOLERANCE:g} % "
                             "jitter is tolerated: resample the recording")
    return idx, period, ratio, jitter


def _fill_gaps(ch, idx, t, data, period, max_gap_s):
    """Rows for the whole grid: a gap (grid points without a sample) becomes NaN rows."""
    path, where = ch.source, ch.where
    step = np.diff(idx)
    gaps = []
    for j in np.flatnonzero(step > 1):
        n_miss = int(step[j] - 1)
        gap_s = n_miss * period
        if max_gap_s is None or gap_s > max_gap_s:
            allowed = ("no gap is allowed here" if max_gap_s is None else
                       f"up to dropout_s = {_g(max_gap_s)} s is filled with missing samples")
            raise RecordingError(f"{path}, {where(j + 1)}: the time stamps jump from {_g(t[j])} "
                                 f"s to {_g(t[j + 1])} s: {n_miss} samples ({_g(gap_s)} s) are "
                                 f"missing and {allowed}; split the recording at "
                                 f"{where(j + 1)}")
        at = where(j + 1).split()
        gaps.append({at[0]: int(at[1]), "t_s": float(t[j]), "missing_samples": n_miss})
    n = int(idx[-1]) + 1 if idx.size else 0
    if n == len(t):
        return (), t[0] + np.arange(n) * period if n else t, data
    full = np.full((n, data.shape[1]), np.nan)
    full[idx] = data
    return tuple(gaps), t[0] + np.arange(n) * period, full


def to_model_rate(u: np.ndarray, y: np.ndarray, ratio: int, u_hold: np.ndarray,
                  u_next: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
    """Recorded rows (n, n_u), (n, n_y) -> rows at the model's T for the bank.

    Row ``i`` of the recording becomes ``ratio`` model steps: the recorded sample, then
    ``ratio - 1`` steps whose measurements are NaN (the bank predicts through them, skipping the
    update) and whose inputs run linearly from the recorded input ``i`` to ``i + 1``.  A missing
    (NaN) input sample stays missing at its own step (the bank holds and counts it); the steps
    around it interpolate from the last finite input (``u_hold``, carried between chunks) to the
    next finite one (or hold it).  ``u_next`` is the input of the row after the chunk (None: the
    chunk ends the recording, its last row has no steps after it).

    Returns
    -------
    u_T, y_T : (m, n_u), (m, n_y) with ``m = n * ratio`` (``(n - 1) * ratio + 1`` at the end)
    n_between : number of the added (measurement-less) steps
    u_hold : (n_u,) the last finite input, to carry into the next chunk
    """
    n, n_u = u.shape
    if ratio == 1:
        return u, y, 0, u_hold
    held = np.empty_like(u)
    last = np.array(u_hold, dtype=float)
    for i in range(n):                        # forward fill of missing inputs (rare: a loop is ok)
        row = u[i]
        if np.all(np.isfinite(row)):
            last = row
        else:
            last = np.where(np.isfinite(row), row, last)
        held[i] = last
    nxt = np.empty_like(u)
    nxt[:-1] = u[1:]
    nxt[-1] = u_next if u_next is not None else held[-1]
    nxt = np.where(np.isfinite(nxt), nxt, held)
    frac = np.arange(ratio) / ratio                                   # (ratio,)
    u_T = held[:, None, :] + frac[None, :, None] * (nxt - held)[:, None, :]
    u_T[:, 0, :] = u                                                  # the recorded samples
    y_T = np.full((n, ratio, y.shape[1]), np.nan)
    y_T[:, 0, :] = y
    m = n * ratio if u_next is not None else (n - 1) * ratio + 1
    return (u_T.reshape(n * ratio, n_u)[:m], y_T.reshape(n * ratio, y.shape[1])[:m],
            m - n, held[-1].copy())
