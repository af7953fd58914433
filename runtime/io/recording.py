"""Recordings: CSV with a header naming ``t`` (s) and the bank's input and measurement columns
(for the EHA ``t, i_c, x, pm`` in A, m, Pa), sampled at the model's period T.

``study`` writes its simulated recording in this format so it can be replayed by ``diagnose``.
Values are written with 17 significant digits, so a replay sees exactly what the study's bank saw.
"""

from __future__ import annotations

import ctypes
import functools
import io
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import RecordingError, shown

PERIOD_TOLERANCE = 1e-3   # relative deviation of a time step from T that is accepted
MAX_MAGNITUDE = 1e12      # no SI signal of an actuator (A, m, Pa) comes near this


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
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        self._fh.close()
        if os.path.exists(self._tmp):
            os.unlink(self._tmp)


def read_recording(path: str | Path, columns: list[str], T: float) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a recording; return ``(t (n,), data (n, len(columns)))``.

    NaN (or an empty field) marks a missing sample of a measurement; time and inputs must be
    complete.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: cannot be read ({exc})") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise RecordingError(f"{path}: empty; expected a header line naming t,{','.join(columns)}")
    header = [h.strip() for h in lines[0].split(",")]
    need = ["t", *columns]
    missing = [c for c in need if c not in header]
    if missing:
        raise RecordingError(f"{path}, line 1: missing column(s) {', '.join(missing)}; the header "
                             f"must name {','.join(need)} (got {','.join(header)})")
    if len(set(header)) != len(header):
        raise RecordingError(f"{path}, line 1: duplicate column names in {','.join(header)}")
    rows = lines[1:]
    if not any(r.strip() for r in rows):
        raise RecordingError(f"{path}: no samples after the header")
    try:   # fast path; any irregularity falls through to the line-by-line check below
        values = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", ndmin=2)
        if values.shape != (len(rows), len(header)):
            raise ValueError
    except ValueError:
        values = _parse_lines(path, rows, header)
    return _validated(path, values, header, columns, T)


def _parse_lines(path, rows, header) -> np.ndarray:
    values = np.empty((len(rows), len(header)))
    for i, ln in enumerate(rows):
        fields = ln.split(",")
        if len(fields) != len(header):
            raise RecordingError(f"{path}, line {i + 2}: expected {len(header)} fields, got "
                                 f"{len(fields)}")
        for j, f in enumerate(fields):
            f = f.strip()
            try:
                values[i, j] = float(f) if f else np.nan
            except ValueError:
                raise RecordingError(f"{path}, line {i + 2}, column {header[j]}: not a number: "
                                     f"{f!r}") from None
    return values


def _validated(path, values, header, columns, T):
    t = values[:, header.index("t")]
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(f"{path}, line {bad + 2}: t is missing or not finite")
    if t.size > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            bad = int(np.flatnonzero(dt <= 0)[0])
            raise RecordingError(f"{path}, line {bad + 3}: time stamps must increase strictly "
                                 f"(t = {shown(t[bad + 1])} after {shown(t[bad])}); sort the file "
                                 "and remove duplicates")
        off = np.abs(dt - T) > PERIOD_TOLERANCE * T
        if np.any(off):
            bad = int(np.flatnonzero(off)[0])
            raise RecordingError(f"{path}, line {bad + 3}: sample period {shown(dt[bad])} s "
                                 f"differs from the model's T = {shown(T)} s; resample the "
                                 "recording to T")
    data = values[:, [header.index(c) for c in columns]]
    with np.errstate(invalid="ignore"):
        bad = np.isinf(data) | (np.abs(data) > MAX_MAGNITUDE)
    if bad.any():
        i, j = (int(v[0]) for v in np.nonzero(bad))
        raise RecordingError(f"{path}, line {i + 2}, column {columns[j]}: value "
                             f"{shown(data[i, j])} is not a plausible SI value (|v| > {MAX_MAGNITUDE:g} or infinite); a "
                             "missing sample is written as NaN or left empty")
    return t, data
