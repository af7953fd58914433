"""The command line as a user runs it: exit codes, outputs, and errors that name the field."""

import json
import re

import pytest
from cli_support import REPO, run_cli


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    """``ehafdd paper --no-figures`` run once for this module: its output folder."""
    out = tmp_path_factory.mktemp("paper")
    r = run_cli(["paper", "--out", str(out), "--no-figures"])
    assert r.returncode == 0, r.stderr
    return out


def readme_results(text: str) -> dict[str, dict]:
    """The README's results table (after its ``<!-- results: ... -->`` marker), per case:
    ``diagnosis``, ``detection_ms``, ``isolation_ms`` (None for "-") and ``estimates``
    (parameter name -> [E1, E2, E3] in the table's display unit)."""
    start = text.index("<!-- results:")
    lines = text[start:].splitlines()[1:]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = {}
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        cells = dict(zip(header, (c.strip() for c in line.strip().strip("|").split("|"))))
        ms = lambda s: None if s == "-" else float(s)
        est = {}
        m = re.fullmatch(r"(\w+) ([\d. /]+) \S+", cells["estimates E1 / E2 / E3"])
        if m:
            est[m.group(1)] = [float(v) for v in m.group(2).split("/")]
        rows[cells["case"]] = {"diagnosis": cells["diagnosis"], "obtained": cells["obtained"],
                               "detection_ms": ms(cells["first flag [ms]"]),
                               "isolation_ms": ms(cells["isolated [ms]"]), "estimates": est}
    return rows


def test_readme_results_are_what_paper_computes(paper_out):
    """Every delay, diagnosis, signature and final estimate the README publishes equals what
    ``ehafdd paper`` computes now (delays as ``dmatrix.json`` rounds them, estimates in the
    manifest's display units as ``dmatrix.md`` rounds them)."""
    published = readme_results((REPO / "README.md").read_text())
    table = json.loads((paper_out / "dmatrix.json").read_text())
    manifest = json.loads((REPO / "generated/eha/manifest.json").read_text())
    params = {s["name"]: s for s in manifest["states"] if s["kind"] == "parameter"}
    computed = {row["scenario"]: row for row in table["rows"]}
    assert sorted(published) == sorted(computed)
    for case, pub in published.items():
        row = computed[case]
        bits = " / ".join(f"{k} {''.join(map(str, v))}" for k, v in row["signature"].items())
        assert (pub["diagnosis"], pub["obtained"]) == (row["diagnosis"], bits), case
        assert pub["detection_ms"] == row["detection_ms"], (case, "first flag")
        assert pub["isolation_ms"] == row["isolation_ms"], (case, "isolated")
        for name, values in pub["estimates"].items():
            s = params[name]
            now = [round(row["estimates"][e][s["fault"]] * s["display_factor"])
                   for e in row["estimates"]]
            assert values == now, (case, name)
    # the two process faults publish their estimates; the table is not empty
    assert {c for c, p in published.items() if p["estimates"]} == {"flex-seal-fault",
                                                                   "bulk-modulus-fault"}


def test_paper_reproduces_table_2(paper_out):
    tmp_path = paper_out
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
