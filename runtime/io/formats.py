"""Recording file formats: a file (or a pandas DataFrame) -> its named channels and time base.

The format is chosen by the file's extension:

===================  =========================================================================
``.csv``             comma-separated, one header line (:mod:`runtime.io.csvread`); time: a column
``.mat``             MATLAB v4/v5/v7 (scipy.io): one vector variable per channel, or one struct
                     whose fields are the channels; v7.3 (an HDF5 file, h5py): one dataset per
                     channel; time: a variable
``.parquet``         Apache Parquet (pyarrow): one column per channel; time: a column, or the
                     stored pandas index
``.h5``, ``.hdf5``   HDF5 (h5py): one 1-D dataset per channel in the root group (or in its only
                     group, descending), or one compound dataset (a table) whose fields are the
                     channels; time: a dataset or field
``.tdms``            NI TDMS (npTDMS): the channels of every group (``group/channel`` where a
                     name occurs in two groups); time: the waveform properties ``wf_start_offset``
                     and ``wf_increment`` (or a channel)
``.mf4``, ``.mdf``   ASAM MDF 3/4 (asammdf): channels by name; time: the master channel of their
                     channel group (or a channel)
===================  =========================================================================

Every reader returns :class:`Channels`; :func:`runtime.io.recording.read_recording` maps the
names and units (:mod:`runtime.io.columns`) and validates the samples for all formats alike.
The readers beyond CSV need the optional extra ``pip install 'ehafdd[formats]'``; a missing
library is a one-line :class:`~runtime.errors.RecordingError` naming the extra.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from .csvread import parse_rows, read_csv_fast, read_csv_text

EXTENSIONS = {".csv": "csv", ".mat": "mat", ".parquet": "parquet", ".h5": "hdf5",
              ".hdf5": "hdf5", ".tdms": "tdms", ".mf4": "mdf", ".mdf": "mdf"}
EXTRA = "pip install 'ehafdd[formats]'"
FRAME = "<DataFrame>"


@dataclass(frozen=True)
class Channels:
    """The channels of one recording as its file holds them, before names and units are mapped.

    ``names`` are every channel of the file in its order; ``values`` the channels asked for
    that it has (float64, all of one length); ``time`` the file's own time base in s (TDMS
    waveform, MDF master channel, a DataFrame's index) or None when the time is a channel;
    ``time_base`` says which; ``kind`` is the format (``csv``, ``mat``, ``parquet``, ``hdf5``,
    ``tdms``, ``mdf``, ``dataframe``).
    """

    source: str
    kind: str
    names: tuple[str, ...]
    values: dict = field(default_factory=dict)
    time: np.ndarray | None = None
    time_base: str = "column"

    def where(self, i: int) -> str:
        """Where sample ``i`` (0-based) is, for a message: its line in a CSV file, else its
        index."""
        return f"line {i + 2}" if self.kind == "csv" else f"sample {i}"

    @property
    def n(self) -> int:
        """Number of samples (0 when no channel was read)."""
        arrays = list(self.values.values()) + ([self.time] if self.time is not None else [])
        return len(arrays[0]) if arrays else 0


def recording_format(path: Path) -> str:
    """The format of a recording file by its extension (case-insensitive).

    Raises
    ------
    RecordingError
        An extension not in :data:`EXTENSIONS`.
    """
    kind = EXTENSIONS.get(path.suffix.lower())
    if kind is None:
        raise RecordingError(f"{path}: unknown recording format {path.suffix or '(none)'!r}; "
                             f"expected one of {', '.join(EXTENSIONS)} (docs/plants-and-"
                             "recordings.md)")
    return kind


def _need(module: str, path, what: str):
    """Import an optional reader library, or a one-line error naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise RecordingError(f"{path}: reading {what} needs the Python package {top!r}, which "
                             f"is not installed: {EXTRA}") from None


def _vector(path, name: str, a) -> np.ndarray:
    """A channel as a float64 vector ((n,), (1, n) and (n, 1) accepted)."""
    a = np.asarray(a)
    if a.ndim > 1 and sum(s > 1 for s in a.shape) <= 1:
        a = a.reshape(-1)
    if a.ndim != 1:
        raise RecordingError(f"{path}: channel {name!r} has shape {a.shape}; expected one "
                             "value per sample (a vector)")
    if a.dtype.kind in "mM":
        return _seconds(a)
    if a.dtype.kind not in "biuf":
        raise RecordingError(f"{path}: channel {name!r} is not numeric (dtype {a.dtype}); "
                             "expected numbers")
    return a.astype(float, copy=False)


def _seconds(a: np.ndarray) -> np.ndarray:
    """Time stamps as seconds: a timedelta as it is, a datetime from its first sample."""
    if a.dtype.kind == "M":
        a = a - a[0]
    return a.astype("timedelta64[ns]").astype(np.int64) * 1e-9


def _lengths(path, values: dict, time) -> None:
    sizes = {k: len(v) for k, v in values.items()}
    if time is not None:
        sizes["time"] = len(time)
    if len(set(sizes.values())) > 1:
        raise RecordingError(f"{path}: the channels have different lengths ("
                             + ", ".join(f"{k} {v}" for k, v in sizes.items())
                             + "); export them on one time base")


def read_channels(source, wanted: list[str], time_column: str, time_mapped: bool) -> Channels:
    """The channels ``wanted`` of a recording file or a pandas DataFrame, and its time.

    Parameters
    ----------
    source : str, Path or pandas.DataFrame
        The recording.
    wanted : list of str
        Channel names to read (the time column among them); a name the file lacks is left out
        of ``values`` (the caller names it).
    time_column : str
        The channel the time would be in.
    time_mapped : bool
        The column map names the time's channel: that channel then wins over the format's own
        time base.

    Returns
    -------
    Channels

    Raises
    ------
    RecordingError
        Unknown extension, a missing reader library, an unreadable file, channels of
        different lengths or time bases, a channel that is not a numeric vector.
    """
    if not isinstance(source, (str, Path)) and hasattr(source, "columns"):
        return _frame(source, wanted, time_column, time_mapped)
    path = Path(source)
    kind = recording_format(path)
    if kind != "csv" and not path.is_file():
        raise RecordingError(f"{path}: no such file")
    reader = {"csv": _csv, "mat": _mat, "parquet": _parquet, "hdf5": _hdf5, "tdms": _tdms,
              "mdf": _mdf}[kind]
    ch = reader(path, wanted, time_column, time_mapped)
    _lengths(path, ch.values, ch.time)
    return ch


# -- CSV ----------------------------------------------------------------------------------------

def _csv(path: Path, wanted, time_column, time_mapped) -> Channels:
    fast = read_csv_fast(path, wanted)
    if fast is not None:
        header, values = fast
        return Channels(str(path), "csv", tuple(header), values)
    header, rows = read_csv_text(path)
    if header is None:
        return Channels(str(path), "csv", (), {})
    if (not all(w in header for w in wanted) or len(set(header)) != len(header)
            or not any(r.strip() for r in rows)):
        return Channels(str(path), "csv", tuple(header), {})     # the caller names the fault
    values = parse_rows(path, header, rows)
    return Channels(str(path), "csv", tuple(header),
                    {w: values[:, header.index(w)] for w in wanted})


# -- MATLAB -------------------------------------------------------------------------------------

def _mat(path: Path, wanted, time_column, time_mapped) -> Channels:
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(512)
        hdf = fh.read(8)
    if head == b"\x89HDF\r\n\x1a\n" or hdf == b"\x89HDF\r\n\x1a\n":     # v7.3 is HDF5
        return _hdf5(path, wanted, time_column, time_mapped, kind="mat")
    sio = _need("scipy.io", path, "MAT files")
    try:
        info = sio.whosmat(str(path))
    except (ValueError, OSError, NotImplementedError, TypeError) as exc:
        raise RecordingError(f"{path}: not a MAT file scipy can read ({exc})") from None
    names = [n for n, _, cls in info if cls != "struct"]
    structs = [n for n, _, cls in info if cls == "struct"]
    if not any(w in names for w in wanted) and len(structs) == 1:
        s = sio.loadmat(str(path), variable_names=structs, simplify_cells=True)[structs[0]]
        fields = [k for k, v in s.items() if not isinstance(v, dict)]
        return Channels(str(path), "mat", tuple(fields),
                        {w: _vector(path, w, s[w]) for w in wanted if w in fields},
                        time_base=f"struct {structs[0]}")
    present = [w for w in wanted if w in names]
    m = sio.loadmat(str(path), variable_names=present) if present else {}
    return Channels(str(path), "mat", tuple(names), {w: _vector(path, w, m[w]) for w in present})


# -- Parquet ------------------------------------------------------------------------------------

def _parquet(path: Path, wanted, time_column, time_mapped) -> Channels:
    pq = _need("pyarrow.parquet", path, "Parquet files")
    pa = _need("pyarrow", path, "Parquet files")
    try:
        schema = pq.read_schema(str(path))
    except (pa.ArrowException, OSError) as exc:
        raise RecordingError(f"{path}: not a Parquet file pyarrow can read ({exc})") from None
    names = list(schema.names)
    index = _pandas_index(schema)
    read = [w for w in wanted if w in names]
    use_index = time_column not in names and index is not None and index in names
    pf = pq.ParquetFile(str(path))

    def column(name):      # one column at a time: the decoded pages of one are freed before the next
        return _vector(path, name, pf.read(columns=[name], use_threads=False).column(name)
                       .to_numpy())
    values = {w: column(w) for w in read}
    shown = tuple(n for n in names if n != index or index in wanted)
    if use_index:
        return Channels(str(path), "parquet", shown, values, column(index), "index")
    return Channels(str(path), "parquet", shown, values)


def _pandas_index(schema) -> str | None:
    """The column holding a stored pandas index (one level, not a RangeIndex), or None."""
    import json
    meta = (schema.metadata or {}).get(b"pandas")
    if not meta:
        return None
    idx = json.loads(meta).get("index_columns") or []
    return idx[0] if len(idx) == 1 and isinstance(idx[0], str) else None


# -- HDF5 (and MAT v7.3) ------------------------------------------------------------------------

def _hdf5(path: Path, wanted, time_column, time_mapped, kind: str = "hdf5") -> Channels:
    h5py = _need("h5py", path, "HDF5 and MAT v7.3 files" if kind == "mat" else "HDF5 files")
    try:
        f = h5py.File(str(path), "r")
    except OSError as exc:
        raise RecordingError(f"{path}: not an HDF5 file h5py can read ({exc})") from None
    with f:
        g = f
        while True:
            items = [(k, v) for k, v in g.items() if not k.startswith("#")]
            dsets = {k: v for k, v in items if isinstance(v, h5py.Dataset)}
            groups = [v for _, v in items if isinstance(v, h5py.Group)]
            if dsets or len(groups) != 1:
                break
            g = groups[0]
        tables = [v for v in dsets.values() if v.dtype.names]
        where = g.name
        if len(dsets) == 1 and tables:
            d = tables[0]
            names = list(d.dtype.names)
            data = d[()]
            values = {w: _vector(path, w, data[w]) for w in wanted if w in names}
            return Channels(str(path), kind, tuple(names), values, time_base=f"table {d.name}")
        names = list(dsets)
        values = {w: _vector(path, w, dsets[w][()]) for w in wanted if w in names}
        return Channels(str(path), kind, tuple(names), values, time_base=f"group {where}")


# -- TDMS ---------------------------------------------------------------------------------------

def _tdms(path: Path, wanted, time_column, time_mapped) -> Channels:
    nptdms = _need("nptdms", path, "TDMS files")
    try:
        f = nptdms.TdmsFile.open(str(path))      # the metadata; a channel's data when read
    except (OSError, ValueError, KeyError) as exc:
        raise RecordingError(f"{path}: not a TDMS file npTDMS can read ({exc})") from None
    with f:
        return _tdms_channels(path, f, wanted, time_column, time_mapped)


def _tdms_channels(path: Path, f, wanted, time_column, time_mapped) -> Channels:
    chans = [(g.name, c) for g in f.groups() for c in g.channels()]
    count: dict[str, int] = {}
    for _, c in chans:
        count[c.name] = count.get(c.name, 0) + 1
    by_name = {}
    for gname, c in chans:
        by_name[f"{gname}/{c.name}"] = c
        if count[c.name] == 1:
            by_name[c.name] = c
    names = tuple(c.name if count[c.name] == 1 else f"{g}/{c.name}" for g, c in chans)
    values = {w: _vector(path, w, by_name[w][:]) for w in wanted if w in by_name}
    if time_column in by_name and (time_mapped or not _waveform(by_name, wanted, time_column)):
        return Channels(str(path), "tdms", names, values)
    data = [w for w in wanted if w in by_name and w != time_column]
    wf = _waveform(by_name, wanted, time_column)
    if not data or not wf:
        return Channels(str(path), "tdms", names, values, time_base="none")
    bases = {(by_name[w].properties["wf_start_offset"] if "wf_start_offset" in
              by_name[w].properties else 0.0, by_name[w].properties["wf_increment"])
             for w in data}
    if len(bases) > 1:
        raise RecordingError(f"{path}: channels {', '.join(data)} have different waveform "
                             "time bases (wf_start_offset, wf_increment); export them on one")
    offset, inc = bases.pop()
    n = len(values[data[0]])
    values.pop(time_column, None)
    return Channels(str(path), "tdms", names, values,
                    float(offset) + np.arange(n) * float(inc), "wf_increment")


def _waveform(by_name, wanted, time_column) -> bool:
    data = [w for w in wanted if w in by_name and w != time_column]
    return bool(data) and all("wf_increment" in by_name[w].properties for w in data)


# -- MDF ----------------------------------------------------------------------------------------

def _mdf(path: Path, wanted, time_column, time_mapped) -> Channels:
    asammdf = _need("asammdf", path, "MDF files")
    try:
        mdf = asammdf.MDF(str(path))
    except Exception as exc:  # noqa: BLE001 -- asammdf raises its own and builtin types
        raise RecordingError(f"{path}: not an MDF file asammdf can read ({exc})") from None
    try:
        masters = set()
        for g, idx in getattr(mdf, "masters_db", {}).items():
            masters.add(mdf.groups[g].channels[idx].name)
        names = tuple(n for n in mdf.channels_db if n not in masters)
        values, stamps = {}, {}
        for w in wanted:
            if w not in mdf.channels_db:
                continue
            where = mdf.channels_db[w]
            if len(where) > 1:
                raise RecordingError(f"{path}: channel {w!r} occurs in {len(where)} channel "
                                     "groups; export it once")
            sig = mdf.get(w, group=where[0][0], index=where[0][1])
            values[w] = _vector(path, w, sig.samples)
            stamps[w] = (where[0][0], np.asarray(sig.timestamps, dtype=float))
    finally:
        mdf.close()
    if time_column in values and (time_mapped or time_column not in masters):
        return Channels(str(path), "mdf", names, values)
    values.pop(time_column, None)
    data = [w for w in wanted if w in values]
    if not data:
        return Channels(str(path), "mdf", names, values, time_base="none")
    g0, t0 = stamps[data[0]]
    for w in data[1:]:
        g, t = stamps[w]
        if g != g0 and not np.array_equal(t, t0):
            raise RecordingError(f"{path}: channels {data[0]} and {w} lie in channel groups "
                                 f"{g0} and {g} with different time stamps; resample them to "
                                 "one raster (asammdf: MDF.resample)")
    return Channels(str(path), "mdf", names, values, t0, "master channel")


# -- pandas -------------------------------------------------------------------------------------

def _frame(df, wanted, time_column, time_mapped) -> Channels:
    pd = _need("pandas", FRAME, "a DataFrame")
    names = [str(c) for c in df.columns]
    if len(set(names)) != len(names):
        raise RecordingError(f"{FRAME}: duplicate column names in {', '.join(names)}")
    cols = {str(c): c for c in df.columns}
    values = {w: _vector(FRAME, w, df[cols[w]].to_numpy()) for w in wanted if w in cols}
    if time_column in cols:
        return Channels(FRAME, "dataframe", tuple(names), values)
    idx = df.index
    if isinstance(idx, pd.DatetimeIndex) and idx.tz is not None:
        idx = idx.tz_convert("UTC").tz_localize(None)     # UTC: no daylight-saving jumps
    if isinstance(idx, pd.RangeIndex) and idx.name is None:
        return Channels(FRAME, "dataframe", tuple(names), values, time_base="none")
    return Channels(FRAME, "dataframe", tuple(names), values,
                    _vector(FRAME, str(idx.name or "index"), idx.to_numpy()), "index")
