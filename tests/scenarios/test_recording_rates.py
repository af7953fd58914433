"""Issue #13 part 5, done when: ``ehafdd diagnose`` on a 10 kHz recording with columns in mm, bar
and mA gives the same diagnosis as on the 100 kHz SI recording of the same run, for the paper's
fault cases.  The slow recordings are derived from a study's own recording by decimation, unit
conversion and renaming; 1 kHz, a sensor dropout and a gap in the time stamps are checked too."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.cli import main
from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.paper import paper_cases
from runtime.studies.study import run_study

MAP = """t = { column = "time_ms", unit = "ms" }
i_c = { column = "coil_mA", unit = "mA" }
x = { column = "lvdt_mm", unit = "mm" }
pm = { column = "dp_bar", unit = "bar" }
"""
DROPOUT = {"name": "pressure-dropout", "duration_s": 0.5, "seed": 21,
           "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
           "fault": [{"target": "pressure", "mode": "dropout", "start_s": 0.3, "end_s": 0.32}]}
CASES = paper_cases() + [DROPOUT]


def derive(src, dst, ratio: int, drop_rows: slice | None = None):
    """The test stand's file: every ``ratio``-th sample, time in ms, i_c in mA, x in mm, pm in
    bar, renamed columns and an extra one; optionally rows removed (a gap)."""
    a = np.loadtxt(src, delimiter=",", skiprows=1)[::ratio]
    if drop_rows is not None:
        a = np.delete(a, drop_rows, axis=0)
    with open(dst, "w") as fh:
        fh.write("time_ms,coil_mA,lvdt_mm,dp_bar,oil_temp_C\n")
        for r in a:
            fh.write(f"{r[0] * 1e3:.6f},{r[1] * 1e3:.12g},{r[2] * 1e3:.12g},{r[3] / 1e5:.12g},"
                     "41.5\n")
    return dst


def diagnose(rec, out, *extra):
    rc = main(["diagnose", str(rec), "--out", str(out), "--no-figures", *extra])
    assert rc == 0
    return json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Per case: the study's result, its 100 kHz recording, the replay's result."""
    d = tmp_path_factory.mktemp("rates")
    (d / "map.toml").write_text(MAP)
    bank = Bank("eha")
    out = {}
    for case in CASES:
        res = run_study(parse_scenario(case, case["name"]), d / case["name"], figures=False,
                        bank=bank)
        si = diagnose(res["recording"], d / f"{case['name']}-si")
        out[case["name"]] = (res, res["recording"], si, d)
    return out


@pytest.mark.parametrize("name", [c["name"] for c in CASES])
def test_10_khz_in_mm_bar_ma_diagnoses_as_100_khz_si(runs, name, capsys):
    res, rec, si, d = runs[name]
    slow = derive(rec, d / f"{name}-10k.csv", 10)
    r10 = diagnose(slow, d / f"{name}-10k", "--columns", str(d / "map.toml"))
    err = capsys.readouterr().err
    assert "sampled at 10000 Hz: the bank predicts 10 model steps per sample" in err
    assert si["diagnosis"] == res["diagnosis"] == res["expected"]
    assert r10["diagnosis"] == si["diagnosis"], (r10["signature_text"], si["signature_text"])
    info = r10["recording_info"]
    assert info["model_steps_per_sample"] == 10 and info["rate_hz"] == pytest.approx(1e4)
    assert info["ignored_columns"] == ["oil_temp_C"] and info["gap_filled_samples"] == 0
    # the slower rate is not mistaken for missing samples
    if name != "pressure-dropout":
        assert all(not ch["dropout"] and ch["missing_samples"] == 0
                   for ch in r10["sensor_channels"].values())
        assert all(n == 0 for h in r10["filter_health"].values()
                   for n in h["missing_samples"].values())
    else:   # 20 ms of pressure missing: 2000 samples at 100 kHz, 200 at 10 kHz, both dropouts
        assert si["sensor_channels"]["pm"]["missing_samples"] == 2000
        assert r10["sensor_channels"]["pm"]["missing_samples"] == 200
        assert r10["sensor_channels"]["pm"]["longest_gap_s"] == pytest.approx(0.02, rel=0.01)
        assert r10["diagnosis_reason"].startswith("dropout of pressure")
        assert r10["filter_health"]["E1"]["missing_samples"] == {"x": 0, "pm": 200}
    if res["detection_time_s"] is not None:
        # detected about as fast: within 2 ms or half the 100 kHz detection delay (measured:
        # lvdt 0, pressure 0.2, flex seal 0.8, bulk modulus 3.4 ms later of 13.6)
        delay = si["first_flag_at_s"] - res["fault_start_s"]
        assert abs(r10["first_flag_at_s"] - si["first_flag_at_s"]) <= max(2e-3, delay / 2)


@pytest.mark.parametrize("name", ["fault-free", "flex-seal-fault", "bulk-modulus-fault"])
def test_1_khz_still_diagnoses(runs, name):
    res, rec, si, d = runs[name]
    r1 = diagnose(derive(rec, d / f"{name}-1k.csv", 100), d / f"{name}-1k",
                  "--columns", str(d / "map.toml"))
    assert r1["diagnosis"] == si["diagnosis"] == res["expected"]
    assert r1["recording_info"]["model_steps_per_sample"] == 100


def test_gap_in_time_stamps_is_filled_not_a_dropout(runs):
    """5 ms of rows missing from a fault-free 10 kHz file: filled with missing samples, reported
    with the line after the gap, shorter than dropout_s (10 ms): the diagnosis stays none."""
    res, rec, si, d = runs["fault-free"]
    slow = derive(rec, d / "gap-10k.csv", 10, drop_rows=slice(2000, 2050))
    r = diagnose(slow, d / "gap", "--column", "t=time_ms:ms", "--column", "i_c=coil_mA:mA",
                 "--column", "x=lvdt_mm:mm", "--column", "pm=dp_bar:bar")
    assert r["diagnosis"] == "none"
    assert r["recording_info"]["gaps"] == [{"line": 2002, "t_s": pytest.approx(0.1999),
                                            "missing_samples": 50}]
    assert r["sensor_channels"]["x"]["missing_samples"] == 50
    assert r["sensor_channels"]["x"]["longest_gap_s"] == pytest.approx(0.005)
    assert not r["sensor_channels"]["x"]["dropout"]


def test_the_command_line_in_a_subprocess(runs, cli):
    res, rec, si, d = runs["lvdt-failure"]
    slow = derive(rec, d / "cli-10k.csv", 10)
    r = cli(["diagnose", str(slow), "--columns", str(d / "map.toml"), "--out", str(d / "cli"),
             "--no-figures"])
    assert r.returncode == 0, r.stderr
    assert "diagnosis lvdt" in r.stdout
    bad = cli(["diagnose", str(slow), "--column", "x=lvdt_mm:bar", "--out", str(d / "bad")])
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "x (column 'lvdt_mm'): unit 'bar' is in Pa, but x is in m" in bad.stderr
    assert not (d / "bad").exists()


def test_fault_start_gives_the_delays_on_a_10_khz_recording(runs, capsys):
    """``diagnose --fault-start``: the test log's fault time gives the delays; at 10 kHz they are
    the 100 kHz study's within 2 ms (measured: detected 7.5 / isolated 9.6 ms against 6.7 / 8.1
    ms -- with a tenth of the samples the stiffness estimate reaches its threshold later)."""
    res, rec, si, d = runs["flex-seal-fault"]
    slow = derive(rec, d / "fs-start-10k.csv", 10)
    r10 = diagnose(slow, d / "fs-start-10k", "--columns", str(d / "map.toml"),
                   "--fault-start", str(res["fault_start_s"]))
    out = capsys.readouterr().out
    assert r10["diagnosis"] == "flex_seal" and r10["false_alarm"] is False
    start = res["fault_start_s"]
    assert r10["detection_time_s"] == pytest.approx(r10["first_flag_at_s"] - start, abs=1e-12)
    assert r10["isolation_time_s"] == pytest.approx(r10["diagnosis_settled_at_s"] - start,
                                                    abs=1e-12)
    assert res["detection_time_s"] <= r10["detection_time_s"] <= res["detection_time_s"] + 2e-3
    assert res["isolation_time_s"] <= r10["isolation_time_s"] <= res["isolation_time_s"] + 2e-3
    assert f"isolated {r10['isolation_time_s'] * 1e3:.1f} ms after the fault" in out
    assert main(["diagnose", str(slow), "--out", str(d / "bad"), "--no-figures", "--columns",
                 str(d / "map.toml"), "--fault-start", "-1"]) == 2
    assert "--fault-start: -1 s is outside the recording" in capsys.readouterr().err
