"""The same fault recording in every format is the same diagnosis: a simulated LVDT failure
(0.25 s at 100 kHz) written as CSV by ``study``'s writer and, from the CSV's numbers, in MAT,
Parquet, HDF5, TDMS and MDF4 by each format's own library and as a pandas DataFrame.  Every one
gives the CSV's verdict, signature, timeline and byte-identical estimates; the DataFrames
``runtime.diagnose`` returns hold the run's own arrays."""

import json

import numpy as np
import pytest

from runtime import Bank, diagnose, run_frame
from runtime.export.conformance import simulate_recording
from runtime.studies.study import run_recording

pytestmark = pytest.mark.codegen

CASE = {"name": "lvdt-failure", "duration_s": 0.25, "seed": 2,
        "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
        "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("formats")
    bank = Bank("eha")
    csv = simulate_recording(CASE, bank, d / "rec.csv")
    a = np.loadtxt(csv, delimiter=",", skiprows=1)
    return bank, d, csv, a


def _write(kind, d, a):
    t, names = a[:, 0], ["i_c", "x", "pm"]
    chans = {"t": t, **{n: a[:, j + 1] for j, n in enumerate(names)}}
    if kind == "mat":
        import scipy.io
        scipy.io.savemat(d / "rec.mat", {k: v.reshape(-1, 1) for k, v in chans.items()})
        return d / "rec.mat"
    if kind == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.table(chans), d / "rec.parquet")
        return d / "rec.parquet"
    if kind == "hdf5":
        import h5py
        with h5py.File(d / "rec.h5", "w") as f:
            for k, v in chans.items():
                f.create_dataset(k, data=v)
        return d / "rec.h5"
    if kind == "tdms":
        from nptdms import ChannelObject, TdmsWriter
        with TdmsWriter(d / "rec.tdms") as w:
            w.write_segment([ChannelObject("stand", k, v, properties={"wf_increment": 1e-5,
                                                                      "wf_start_offset": 0.0})
                             for k, v in chans.items() if k != "t"])
        return d / "rec.tdms"
    if kind == "mdf":
        from asammdf import MDF, Signal
        mdf = MDF(version="4.10")
        mdf.append([Signal(v, t, name=k) for k, v in chans.items() if k != "t"])
        mdf.save(d / "rec.mf4", overwrite=True)
        mdf.close()
        return d / "rec.mf4"
    import pandas as pd
    return pd.DataFrame({k: v for k, v in chans.items() if k != "t"},
                        index=pd.Index(t, name="t"))


def test_every_format_gives_the_csv_diagnosis_and_estimates(recorded):
    bank, d, csv, a = recorded
    ref = diagnose(csv, bank=bank)
    assert ref.diagnosis == "lvdt" and ref.result["signature_text"] == "FS 110 / BM 110"
    assert ref.result["recording_info"]["samples"] == 25001
    for kind in ("mat", "parquet", "hdf5", "tdms", "mdf", "dataframe"):
        got = diagnose(_write(kind, d, a), bank=bank)
        for key in ("diagnosis", "signature", "timeline", "diagnoses", "first_flag_at_s",
                    "diagnosis_settled_at_s", "estimates", "sensor_channels", "filter_health"):
            assert got.result[key] == ref.result[key], (kind, key)
        assert got.data.estimates.tobytes() == ref.data.estimates.tobytes(), kind
        assert got.data.t.tobytes() == ref.data.t.tobytes(), kind


def test_the_cli_diagnoses_a_parquet_file_and_writes_its_format(recorded, capsys):
    from runtime.cli import main
    bank, d, csv, a = recorded
    path = _write("parquet", d, a)
    assert main(["diagnose", str(path), "--out", str(d / "out"), "--no-figures",
                 "--fault-start", "0.15"]) == 0
    assert "diagnosis lvdt (FS 110 / BM 110)" in capsys.readouterr().out
    res = json.loads((d / "out" / "result.json").read_text())
    assert res["recording_info"]["format"] == "parquet" and res["scenario"] == "rec"
    assert res["detection_time_s"] == pytest.approx(
        run_recording(csv, d / "out-csv", figures=False,
                      fault_start_s=0.15)["detection_time_s"], abs=0)


def test_results_as_dataframes_hold_the_runs_arrays(recorded, tmp_path):
    bank, d, csv, a = recorded
    res = diagnose(_write("dataframe", d, a), bank=bank, out=tmp_path / "o", figures=False)
    est, flags, tl = res.estimates, res.flags, res.timeline
    assert est.index.name == "t_s" and len(est) == len(res.data.t)
    assert est[("E2", "beta")].to_numpy().tobytes() == res.data.estimates[:, 1, 4].tobytes()
    assert list(flags.columns) == ["FS1", "FS2", "FS3", "BM1", "BM2", "BM3"]
    last = flags.iloc[-1]
    assert {k: [int(last[f"{k}{i}"]) for i in (1, 2, 3)] for k in ("FS", "BM")} == \
        res.result["final_flags"]
    assert list(tl.columns) == ["t_s", "candidate"] and tl["candidate"].iloc[-1] == "lvdt"
    assert json.loads((tmp_path / "o" / "result.json").read_text())["diagnosis"] == "lvdt"
    # a flag is up from the first flag time the result reports, not before
    up = flags.any(axis=1)
    assert up.idxmax() == pytest.approx(res.result["first_flag_at_s"], abs=0)
    # Bank.run's histories as a frame
    run = bank.run(a[:1000, 1:2], a[:1000, 2:4])
    fr = run_frame(bank, run)
    assert fr.shape == (1000, 18)
    assert fr[("E1", "Ksd")].to_numpy().tobytes() == run.x[:, 0, 3].tobytes()
    assert fr.index[-1] == pytest.approx(999e-5, rel=1e-12)
