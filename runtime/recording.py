"""Recordings: CSV with a header naming ``t`` (s) and the bank's input and measurement columns
(for the EHA ``t, i_c, x, pm`` in A, m, Pa), sampled at the model's period T.

``study`` writes its simulated recording in this format so it can be replayed by ``diagnose``.
Values are written with 17 significant digits, so a replay sees exactly what the study's bank saw.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .atomic import write_text
from .errors import RecordingError

PERIOD_TOLERANCE = 1e-3   # relative deviation of a time step from T that is accepted


def write_recording(path: str | Path, t: np.ndarray, columns: list[str], data: np.ndarray) -> Path:
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([t, data]), delimiter=",", fmt="%.17g",
               header=",".join(["t", *columns]), comments="")
    return write_text(path, buf.getvalue())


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
    rows = [ln for ln in lines[1:]]
    if not any(r.strip() for r in rows):
        raise RecordingError(f"{path}: no samples after the header")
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
    t = values[:, header.index("t")]
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(f"{path}, line {bad + 2}: t is missing or not finite")
    if t.size > 1:
        dt = np.diff(t)
        if np.any(dt <= 0):
            bad = int(np.flatnonzero(dt <= 0)[0])
            raise RecordingError(f"{path}, line {bad + 3}: time stamps must increase strictly "
                                 f"(t = {t[bad + 1]!r} after {t[bad]!r}); sort the file and "
                                 "remove duplicates")
        off = np.abs(dt - T) > PERIOD_TOLERANCE * T
        if np.any(off):
            bad = int(np.flatnonzero(off)[0])
            raise RecordingError(f"{path}, line {bad + 3}: sample period {dt[bad]!r} s differs "
                                 f"from the model's T = {T!r} s; resample the recording to T")
    data = values[:, [header.index(c) for c in columns]]
    return t, data
