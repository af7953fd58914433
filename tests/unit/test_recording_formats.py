"""Recordings in the formats test stands write: every format, written by its own library, reads
into the same samples as the CSV of the same values; column maps and units, the formats' own
time bases, jitter and gaps go through the same rules; a missing library is a one-line error
naming the extra; the compiled CSV parser gives the doubles Python's float() gives."""

import random
import sys

import numpy as np
import pytest

from runtime.errors import RecordingError
from runtime.io.recording import read_recording

T = 1e-5
SIGNALS = {"i_c": "A", "x": "m", "pm": "Pa"}
NAMES = ["i_c", "x", "pm"]


def samples(n=400, seed=0):
    rng = np.random.default_rng(seed)
    data = np.column_stack([rng.normal(0, 1e-3, n), rng.normal(0, 1e-3, n),
                            rng.normal(5e6, 1e6, n)])
    data[7, 2] = np.nan            # a missing pressure sample
    data[11, 1] = np.inf           # a failing sensor's value: read as it is
    return np.arange(n) * T, data


def write_csv(path, t, data, header="t,i_c,x,pm"):
    lines = [header] + [",".join(repr(float(v)) for v in (tk, *r)) for tk, r in zip(t, data)]
    path.write_text("\n".join(lines) + "\n")
    return path


def cols(t, data):
    return {"t": t, **{n: data[:, j] for j, n in enumerate(NAMES)}}


# -- writers: each format by its own library ------------------------------------------------

def w_mat(path, t, data):
    import scipy.io
    scipy.io.savemat(path, {k: v.reshape(-1, 1) for k, v in cols(t, data).items()})


def w_mat_struct(path, t, data):
    import scipy.io
    scipy.io.savemat(path, {"rec": cols(t, data)})


def w_mat73(path, t, data):
    """MATLAB's v7.3 layout: a 512-byte user block with the MAT header, then HDF5; a column
    vector n x 1 is the dataset (1, n)."""
    import h5py
    with h5py.File(path, "w", userblock_size=512) as f:
        for k, v in cols(t, data).items():
            d = f.create_dataset(k, data=v.reshape(1, -1))
            d.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Dec 21 10:00:00 2026 "
                 b"HDF5 schema 1.00 .".ljust(116) + b"\x00" * 8 + b"\x00\x02IM")


def w_parquet(path, t, data):
    import pyarrow as pa
    import pyarrow.parquet as pq
    pq.write_table(pa.table(cols(t, data)), path)


def w_parquet_index(path, t, data):
    """pandas writes its (float) index as a column named in the file's pandas metadata."""
    import pandas as pd
    pd.DataFrame(data, columns=NAMES, index=pd.Index(t)).to_parquet(path)


def w_h5(path, t, data):
    import h5py
    with h5py.File(path, "w") as f:
        for k, v in cols(t, data).items():
            f.create_dataset(k, data=v)


def w_h5_group(path, t, data):
    import h5py
    with h5py.File(path, "w") as f:
        g = f.create_group("stand").create_group("run1")
        for k, v in cols(t, data).items():
            g.create_dataset(k, data=v)


def w_h5_table(path, t, data):
    import h5py
    table = np.zeros(len(t), dtype=[("t", "f8"), ("i_c", "f8"), ("x", "f8"), ("pm", "f8")])
    for k, v in cols(t, data).items():
        table[k] = v
    with h5py.File(path, "w") as f:
        f.create_dataset("recording", data=table)


def w_tdms(path, t, data):
    """NI's waveform channels: no time channel, ``wf_increment`` and ``wf_start_offset``."""
    from nptdms import ChannelObject, TdmsWriter
    props = {"wf_increment": float(t[1] - t[0]), "wf_start_offset": float(t[0])}
    with TdmsWriter(path) as w:
        w.write_segment([ChannelObject("stand", n, data[:, j], properties=props)
                         for j, n in enumerate(NAMES)])


def w_mdf(path, t, data):
    """MDF4: the channels of one channel group on its master (time) channel."""
    from asammdf import MDF, Signal
    mdf = MDF(version="4.10")
    mdf.append([Signal(data[:, j], t, name=n, unit=u) for j, (n, u) in
                enumerate(SIGNALS.items())])
    mdf.save(path, overwrite=True)
    mdf.close()


WRITERS = {"mat": (w_mat, ".mat"), "mat-struct": (w_mat_struct, ".mat"),
           "mat-v7.3": (w_mat73, ".mat"), "parquet": (w_parquet, ".parquet"),
           "parquet-pandas-index": (w_parquet_index, ".parquet"), "hdf5": (w_h5, ".h5"),
           "hdf5-group": (w_h5_group, ".hdf5"), "hdf5-table": (w_h5_table, ".h5"),
           "tdms": (w_tdms, ".tdms"), "mdf4": (w_mdf, ".mf4")}


@pytest.mark.parametrize("kind", list(WRITERS))
def test_each_format_reads_the_samples_of_the_csv(tmp_path, kind):
    t, data = samples()
    ref = read_recording(write_csv(tmp_path / "r.csv", t, data), SIGNALS, T)
    writer, ext = WRITERS[kind]
    writer(tmp_path / f"r{ext}", t, data)
    rec = read_recording(tmp_path / f"r{ext}", SIGNALS, T)
    np.testing.assert_array_equal(rec.data, ref.data)        # NaN and inf where they were
    np.testing.assert_array_equal(rec.t, ref.t)
    assert rec.data.tobytes() == ref.data.tobytes()
    assert (rec.ratio, rec.gaps, rec.ignored) == (1, (), ())
    assert rec.format == {"mat-struct": "mat", "mat-v7.3": "mat", "parquet-pandas-index":
                          "parquet", "hdf5-group": "hdf5", "hdf5-table": "hdf5",
                          "mdf4": "mdf"}.get(kind, kind)
    assert rec.info()["time_base"] == {"tdms": "wf_increment", "mdf4": "master channel",
                                       "parquet-pandas-index": "index"}.get(kind, "column")


def test_a_waveform_with_its_own_start_and_increment(tmp_path):
    """TDMS time is wf_start_offset + k wf_increment, at 20 kHz here (5 model steps)."""
    t, data = samples(200)
    t = 0.25 + np.arange(200) * 5 * T
    w_tdms(tmp_path / "r.tdms", t, data)
    rec = read_recording(tmp_path / "r.tdms", SIGNALS, T)
    assert rec.ratio == 5 and rec.t[0] == 0.25
    assert rec.period == pytest.approx(5 * T, rel=1e-12)


def test_units_and_column_maps_apply_to_every_format(tmp_path):
    """The stand's names and units (ms, mA, mm, bar) in Parquet and MDF, mapped as for CSV."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    t, data = samples()
    ref = read_recording(write_csv(tmp_path / "r.csv", t, data), SIGNALS, T)
    stand = {"time_ms": t * 1e3, "coil_mA": data[:, 0] * 1e3, "lvdt_mm": data[:, 1] * 1e3,
             "dp_bar": data[:, 2] / 1e5, "temp_C": np.full(len(t), 40.0)}
    cmap = {"t": {"column": "time_ms", "unit": "ms"}, "i_c": {"column": "coil_mA", "unit": "mA"},
            "x": {"column": "lvdt_mm", "unit": "mm"}, "pm": {"column": "dp_bar", "unit": "bar"}}
    pq.write_table(pa.table(stand), tmp_path / "s.parquet")
    write_csv(tmp_path / "s.csv", stand["time_ms"],
              np.column_stack([stand[k] for k in list(stand)[1:]]),
              header=",".join(stand))
    a = read_recording(tmp_path / "s.parquet", SIGNALS, T, cmap)
    b = read_recording(tmp_path / "s.csv", SIGNALS, T, cmap)
    assert a.data.tobytes() == b.data.tobytes() and a.t.tobytes() == b.t.tobytes()
    np.testing.assert_allclose(a.data, ref.data, rtol=1e-14)   # the same values, in SI
    assert a.ignored == ("temp_C",)
    assert a.info()["columns"]["pm"] == {"column": "dp_bar", "unit": "bar", "factor": 1e5}
    # a channel the map names but the file lacks: one line naming it and what the file holds
    with pytest.raises(RecordingError) as err:
        read_recording(tmp_path / "s.parquet", SIGNALS, T, {**cmap, "x": {"column": "lvdt"}})
    assert "s.parquet: missing channel(s) lvdt; the recording must hold time_ms, coil_mA, lvdt" \
        in str(err.value) and "it holds time_ms, coil_mA, lvdt_mm, dp_bar, temp_C" in str(err.value)


def test_a_mapped_time_channel_wins_over_the_waveform(tmp_path):
    from nptdms import ChannelObject, TdmsWriter
    t, data = samples(100)
    props = {"wf_increment": 1.0, "wf_start_offset": 0.0}      # a wrong waveform time base
    with TdmsWriter(tmp_path / "r.tdms") as w:
        w.write_segment([ChannelObject("g", "time_ms", t * 1e3)]
                        + [ChannelObject("g", n, data[:, j], properties=props)
                           for j, n in enumerate(NAMES)])
    rec = read_recording(tmp_path / "r.tdms", SIGNALS, T, {"t": {"column": "time_ms",
                                                                 "unit": "ms"}})
    assert rec.ratio == 1 and rec.info()["time_base"] == "column"
    with pytest.raises(RecordingError, match="sample period 1 s"):   # unmapped: the waveform
        read_recording(tmp_path / "r.tdms", SIGNALS, T)


def test_jitter_and_gaps_in_an_mdf_time_base_follow_the_csv_rules(tmp_path):
    """Jitter (0.5 % of the period) is tolerated, a 3-sample gap is filled with missing samples
    at the sample it follows, a 30 ms gap is refused naming the sample; as for the CSV."""
    n = 300
    t, data = samples(n)
    rng = np.random.default_rng(3)
    t = (np.arange(n) + rng.uniform(-0.005, 0.005, n)) * 10 * T
    keep = np.ones(n, bool)
    keep[100:103] = False
    w_mdf(tmp_path / "r.mf4", t[keep], data[keep])
    rec = read_recording(tmp_path / "r.mf4", SIGNALS, T, max_gap_s=1e-3)
    ref = read_recording(write_csv(tmp_path / "r.csv", t[keep], data[keep]), SIGNALS, T,
                         max_gap_s=1e-3)
    assert rec.data.tobytes() == ref.data.tobytes() and rec.ratio == 10
    assert rec.gaps == ({"sample": 100, "t_s": float(t[99]), "missing_samples": 3},)
    assert ref.gaps == ({"line": 102, "t_s": float(t[99]), "missing_samples": 3},)
    assert 0.004 < rec.max_jitter == ref.max_jitter < 0.01        # offsets from the fitted grid
    keep[200:230] = False
    w_mdf(tmp_path / "g.mf4", t[keep], data[keep])
    with pytest.raises(RecordingError) as err:
        read_recording(tmp_path / "g.mf4", SIGNALS, T, max_gap_s=1e-3)
    assert str(err.value).startswith(f"{tmp_path / 'g.mf4'}, sample 197: the time stamps jump")
    assert "30 samples" in str(err.value) and "split the recording at sample 197" in str(err.value)


def test_non_increasing_time_names_the_sample(tmp_path):
    t, data = samples(50)
    t[20] = t[19]
    w_h5(tmp_path / "r.h5", t, data)
    with pytest.raises(RecordingError, match=r"r\.h5, sample 20: time stamps must increase"):
        read_recording(tmp_path / "r.h5", SIGNALS, T)


LIBRARIES = {".parquet": ["pyarrow", "pyarrow.parquet"], ".h5": ["h5py"], ".tdms": ["nptdms"],
             ".mf4": ["asammdf"]}


@pytest.mark.parametrize("ext", list(LIBRARIES))
def test_a_missing_library_is_one_line_naming_the_extra(tmp_path, monkeypatch, capsys, ext):
    """The import fails as it does where the package is not installed (None in sys.modules
    makes ``import`` raise ImportError); through the CLI it is exit 2, no traceback."""
    from runtime.cli import main
    t, data = samples(50)
    writer = {".parquet": w_parquet, ".h5": w_h5, ".tdms": w_tdms, ".mf4": w_mdf}[ext]
    writer(tmp_path / f"r{ext}", t, data)
    for mod in LIBRARIES[ext]:
        monkeypatch.setitem(sys.modules, mod, None)
    with pytest.raises(RecordingError) as err:
        read_recording(tmp_path / f"r{ext}", SIGNALS, T)
    msg = str(err.value)
    assert "\n" not in msg and f"'{LIBRARIES[ext][0]}', which is not installed" in msg
    assert msg.endswith("pip install 'ehafdd[formats]'")
    rc = main(["diagnose", str(tmp_path / f"r{ext}"), "--out", str(tmp_path / "o"),
               "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 2 and "ehafdd[formats]" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_an_unknown_extension_is_refused_with_the_known_ones(tmp_path):
    write_csv(tmp_path / "r.xlsx", *samples(20))
    with pytest.raises(RecordingError) as err:
        read_recording(tmp_path / "r.xlsx", SIGNALS, T)
    assert str(err.value) == (f"{tmp_path / 'r.xlsx'}: unknown recording format '.xlsx'; "
                              "expected one of .csv, .mat, .parquet, .h5, .hdf5, .tdms, .mf4, "
                              ".mdf (docs/plants-and-recordings.md)")


def test_a_dataframe_with_time_as_index_or_column(tmp_path):
    import pandas as pd
    t, data = samples()
    ref = read_recording(write_csv(tmp_path / "r.csv", t, data), SIGNALS, T)
    by_index = pd.DataFrame(data, columns=NAMES, index=pd.Index(t, name="t"))
    by_column = by_index.reset_index()
    by_timedelta = pd.DataFrame(data, columns=NAMES,
                                index=pd.to_timedelta(np.arange(len(t)) * 10, unit="us"))
    for df in (by_index, by_column, by_timedelta):
        rec = read_recording(df, SIGNALS, T)
        assert rec.data.tobytes() == ref.data.tobytes() and rec.ratio == 1
        np.testing.assert_allclose(rec.t, ref.t, rtol=0, atol=1e-15)
    with pytest.raises(RecordingError, match="no time base of its own"):
        read_recording(by_column.drop(columns="t"), SIGNALS, T)


# -- the compiled CSV parser ----------------------------------------------------------------

def test_the_compiled_parser_gives_the_doubles_of_float(tmp_path):
    """Seeded decimals of every shape (17 digits, fixed, integers, exponents to +-300, numbers
    half-way between two doubles written to 25 digits) against Python's float()."""
    import math
    from runtime.io.csvread import read_csv_fast
    rng = random.Random(7)
    fields = []
    for _ in range(20000):
        k = rng.random()
        if k < 0.3:
            s = "%.17g" % (rng.random() * 10 ** rng.randint(-25, 25))
        elif k < 0.5:
            s = "%.*f" % (rng.randint(0, 20), rng.uniform(-1e4, 1e4))
        elif k < 0.6:
            s = str(rng.randint(-10 ** 20, 10 ** 20))
        elif k < 0.75:
            s = "%.*e" % (rng.randint(0, 25), rng.uniform(-10, 10) * 10 ** rng.randint(-300, 300))
        elif k < 0.8:
            s = rng.choice(["nan", "-inf", "Infinity", "+NaN", "", " 1.5 ", "-0.0", ".5", "5."])
        else:
            d = rng.uniform(0, 1000)
            s = f"{(d + math.nextafter(d, 2000)) / 2:.25g}"
        fields.append(s)
    (tmp_path / "a.csv").write_text("a,b\n" + "\n".join(f"{f},1" for f in fields) + "\n")
    header, values = read_csv_fast(tmp_path / "a.csv", ["a"])
    ref = np.array([float(s) if s.strip() else np.nan for s in fields])
    got = values["a"]
    assert got.tobytes() == ref.tobytes() or (
        np.array_equal(got, ref, equal_nan=True)
        and np.array_equal(np.signbit(got[~np.isnan(ref)]), np.signbit(ref[~np.isnan(ref)])))


@pytest.mark.parametrize("end", ["\n", "\r\n", "\r"])
def test_line_ends_and_what_only_the_line_reader_reads(tmp_path, end):
    """LF, CRLF and CR files read alike through the compiled parser; a field only float()
    reads (``1_0``) sends the file to the line by line reader, which gives the same values."""
    from runtime.io.csvread import read_csv_fast
    t, data = samples(30)
    write_csv(tmp_path / "r.csv", t, data)
    text = (tmp_path / "r.csv").read_text().replace("\n", end)
    (tmp_path / "e.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    ref = read_recording(tmp_path / "r.csv", SIGNALS, T)
    assert read_csv_fast(tmp_path / "e.csv", ["t", "i_c", "x", "pm"]) is not None
    assert read_recording(tmp_path / "e.csv", SIGNALS, T).data.tobytes() == ref.data.tobytes()
    lines = text.split(end)
    fields = lines[5].split(",")
    f = fields[2]
    i = next(i for i in range(len(f) - 1) if f[i].isdigit() and f[i + 1].isdigit())
    fields[2] = f[:i + 1] + "_" + f[i + 1:]                    # 1_234 is 1234 to float()
    lines[5] = ",".join(fields)
    (tmp_path / "u.csv").write_text(end.join(lines))
    assert read_csv_fast(tmp_path / "u.csv", ["t", "i_c", "x", "pm"]) is None
    rec = read_recording(tmp_path / "u.csv", SIGNALS, T)
    assert rec.data.tobytes() == ref.data.tobytes()
