"""Reading the rows of a CSV recording into columns: a compiled strict parser, and the line by line
reader it falls back to.

The compiled parser (``native/csvparse.c``, built and cached like the generated code) reads the
file in blocks and keeps only the columns asked for, so a 100 kHz recording is parsed at the
speed of ``strtod`` without holding its text.  It accepts a strict subset of what Python's
``float()`` accepts (decimal numbers, ``nan``, ``inf``, blank fields; LF, CRLF or CR line ends);
a file it cannot read that way -- text in a field, a wrong field count, a blank line, missing
or duplicate columns -- is read again line by line by :func:`read_csv_text`, which gives the
same values for the same fields and names the line of an error.  Both convert with correct
rounding, so the values are the same doubles either way.
"""

from __future__ import annotations

import ctypes
import functools
import io
from pathlib import Path

import numpy as np

from ..errors import RecordingError

BLOCK = 1 << 23        # bytes read per block by the compiled parser
# line separators of str.splitlines() beyond LF and CR: a header holding one is left to the
# line by line reader, which splits as before
_OTHER_SEPARATORS = "\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


@functools.lru_cache(maxsize=1)
def _parser():
    """The runtime's C CSV parser (compiled and cached like the generated code)."""
    from ..contract.build import build_library
    lib = ctypes.CDLL(str(build_library("ehafdd_csvparse", Path(__file__).parent / "native",
                                        ["csvparse.c"])))
    fn = lib.ehafdd_parse_csv
    fn.restype = ctypes.c_long
    fn.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_int, ctypes.c_void_p, ctypes.c_int,
                   ctypes.c_void_p, ctypes.c_long]
    return fn


def split_header(line: str) -> list[str]:
    """Column names of a header line: comma-separated, blanks and quotes around a name removed."""
    return [h.strip().strip('"').strip("'").strip() for h in line.split(",")]


def read_csv_fast(path: Path, wanted: list[str]) -> tuple[list[str], dict[str, np.ndarray]] | None:
    """The header and the ``wanted`` columns (float64), or None when the file is not strictly
    regular (the caller then reads it with :func:`read_csv_text` for the message or the
    lenient parse).  Raises only for a file that cannot be opened."""
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be read ({exc})") from None
    with fh:
        buf = fh.read(BLOCK)
        if buf.startswith(b"\xef\xbb\xbf"):
            buf = buf[3:]
        ends = [i for i in (buf.find(b"\n"), buf.find(b"\r")) if i >= 0]
        if not ends:
            return None
        cut = min(ends)
        try:
            header_text = buf[:cut].decode("utf-8")
        except UnicodeDecodeError:
            return None
        if any(c in header_text for c in _OTHER_SEPARATORS):
            return None
        header = split_header(header_text)
        if len(set(header)) != len(header) or any(w not in header for w in wanted):
            return None
        cut += 2 if buf[cut:cut + 2] == b"\r\n" else 1
        buf = buf[cut:]
        keep = np.full(len(header), -1, dtype=np.intc)
        for k, w in enumerate(wanted):
            keep[header.index(w)] = k
        try:
            fn = _parser()
        except (RuntimeError, OSError):     # no C compiler (BuildError): the line by line reader
            return None
        parts, tail = [], buf
        while True:
            chunk = fh.read(BLOCK)
            if chunk:
                data = tail + chunk
                last = data.rfind(b"\n")
                if last < 0:
                    last = data.rfind(b"\r")
                if last < 0:                  # no line end yet: read on
                    tail = data
                    continue
                block, tail = data[:last + 1], data[last + 1:]
            else:
                block, tail = tail, b""
            if block:
                cap = block.count(b"\n") + block.count(b"\r") + 1
                out = np.empty((cap, len(wanted)))
                got = fn(block, len(block), len(header), keep.ctypes.data, len(wanted),
                         out.ctypes.data, cap)
                if got < 0:
                    return None
                parts.append(out[:got])
            if not chunk:
                break
    if not parts:
        return None
    values = parts[0] if len(parts) == 1 else np.concatenate(parts)
    if values.shape[0] == 0:
        return None
    return header, {w: values[:, k] for k, w in enumerate(wanted)}


def read_csv_text(path: Path) -> tuple[list[str] | None, list[str]]:
    """The header (None for an empty file or header line) and the data lines of a CSV
    recording, read as text (the lenient reader's first step; :func:`parse_rows` the second).

    Raises
    ------
    RecordingError
        The file is missing, unreadable or not UTF-8.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: cannot be read ({exc})") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        return None, []
    return split_header(lines[0]), lines[1:]


def parse_rows(path: Path, header: list[str], rows: list[str]) -> np.ndarray:
    """The data lines of :func:`read_csv_text` as numbers (n_rows, n_columns): blank fields are
    NaN, any number Python's ``float()`` reads is read.

    Raises
    ------
    RecordingError
        Naming the line: a wrong number of fields, text in a field.
    """
    try:   # numpy's loader first; any irregularity falls through to the line-by-line check
        values = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", ndmin=2)
        if values.shape != (len(rows), len(header)):
            raise ValueError
    except ValueError:
        values = _parse_lines(path, rows, header)
    return values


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
