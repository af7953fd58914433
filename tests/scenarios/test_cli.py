"""The command line as a user runs it: exit codes, outputs, and errors that name the field."""

import json

import pytest


def test_paper_reproduces_table_2(cli, tmp_path):
    r = cli(["paper", "--out", str(tmp_path), "--no-figures"])
    assert r.returncode == 0, r.stderr
    table = json.loads((tmp_path / "dmatrix.json").read_text())
    assert table["all_match"] and table["derived_equals_paper"]
    assert [row["diagnosis"] for row in table["rows"]] == [
        "none", "lvdt", "pressure", "flex_seal", "bulk_modulus"]
    assert "| lvdt-failure | lvdt | FS 110 / BM 110 | FS 110 / BM 110 | lvdt | yes |" in \
        (tmp_path / "dmatrix.md").read_text()
    for case in ("fault-free", "lvdt-failure", "pressure-failure", "flex-seal-fault",
                 "bulk-modulus-fault"):
        assert (tmp_path / case / "result.json").is_file()
        assert (tmp_path / case / "recording.csv").is_file()


def test_study_with_figures_and_recording(cli, repo, tmp_path):
    r = cli(["study", str(repo / "examples/paper/pressure-failure.toml"), "--out", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    assert "diagnosis pressure" in r.stdout
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["signature"] == {"FS": [1, 0, 1], "BM": [1, 0, 1]}
    png = tmp_path / "pressure-failure.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    r = cli(["diagnose", str(tmp_path / "recording.csv"), "--out", str(tmp_path / "d"),
             "--no-figures"])
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "d" / "result.json").read_text())["diagnosis"] == "pressure"


@pytest.mark.parametrize("text, needle", [
    ('duration_s = 0.5\n[[fault]]\ntarget = "lvdt"\nmode = "ofset"\nstart_s = 0.1\n',
     "fault[0].mode: expected one of zero, stuck, bias, gain, drift, noise"),
    ("duration_s = -1\n", "duration_s: expected a positive number"),
    ("", "empty"),
])
def test_bad_scenario_exits_2_and_writes_nothing(cli, tmp_path, text, needle):
    sc = tmp_path / "bad.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    r = cli(["study", str(sc), "--out", str(out)])
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("text, needle", [
    ("t,i_c,x\n0,0,0\n", "missing column(s) pm"),
    ("t,i_c,x,pm\n0,0,0,0\n1.5e-5,0,0,0\n", "sample period"),
    ("t,i_c,x,pm\n0,0,0,0\n0,0,0,0\n", "increase strictly"),
    ("t,i_c,x,pm\n0,0,0,abc\n", "not a number"),
])
def test_bad_recording_exits_2(cli, tmp_path, text, needle):
    rec = tmp_path / "r.csv"
    rec.write_text(text)
    r = cli(["diagnose", str(rec), "--out", str(tmp_path / "o")])
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
