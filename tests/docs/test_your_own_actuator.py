"""docs/your-own-actuator.md, run as written: a model file outside the repository through every
command (generate, observability with --config and --scenario, study, diagnose, calibrate,
campaign, export, each with and without --constants) with no environment variable.

Convention of the page (kept by this test):

- A fenced block opened with ```` ```console ```` is run; every other block is not.
- In a console block a line starting with ``$ `` is a command; the lines after it up to the next
  ``$ `` line belong to it (a here-document's body).  A console block holds no output.
- ``~/ehafdd`` stands for the checkout: it is replaced by the repository root.
- The blocks run in order, in one ``bash -e`` session, in an empty temporary folder, with
  ``ehafdd`` the command of the interpreter running the tests, ``EHAFDD_GENERATED_DIR`` unset
  and a fresh cache (``EHAFDD_CACHE_DIR``, the tests' one way to start cold).

The results the page quotes are then asserted against the files the commands wrote.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cli_support import REPO

PAGE = REPO / "docs" / "your-own-actuator.md"
FENCE = re.compile(r"^```console\n(.*?)^```", re.S | re.M)


def page_commands(text: str) -> list[str]:
    """The commands of the page's console blocks, in order (a command with its here-document)."""
    cmds: list[str] = []
    for block in FENCE.findall(text):
        for line in block.splitlines():
            if line.startswith("$ "):
                cmds.append(line[2:])
            elif cmds and line.strip():
                cmds[-1] += "\n" + line
            elif cmds:
                cmds[-1] += "\n"
    return cmds


def test_the_page_has_runnable_blocks_for_every_command():
    cmds = page_commands(PAGE.read_text())
    verbs = {c.split()[1] for c in cmds if c.startswith("ehafdd ")}
    assert verbs == {"generate", "study", "diagnose", "observability", "calibrate", "campaign",
                     "export", "tune"}
    for verb in ("study", "diagnose", "observability", "campaign", "export"):
        plain = [c for c in cmds if c.startswith(f"ehafdd {verb} ") and "--constants" not in c]
        calibrated = [c for c in cmds if c.startswith(f"ehafdd {verb} ") and "--constants" in c]
        assert plain and calibrated, verb
    assert all("--model ema.py" in c for c in cmds if c.startswith("ehafdd "))
    assert not any("EHAFDD_" in c for c in cmds)


@pytest.fixture(scope="module")
def walked(tmp_path_factory):
    """Run the page's commands; return the working folder the page creates."""
    home = tmp_path_factory.mktemp("user")
    bindir = home / "bin"
    bindir.mkdir()
    (bindir / "ehafdd").write_text(f"#!/bin/sh\nexec {sys.executable} -m runtime \"$@\"\n")
    (bindir / "ehafdd").chmod(0o755)
    script = "\n".join(c.replace("~/ehafdd", str(REPO)) for c in page_commands(PAGE.read_text()))
    env = {k: v for k, v in os.environ.items() if not k.startswith("EHAFDD_")}
    env.update(PATH=f"{bindir}{os.pathsep}{env.get('PATH', '')}",
               EHAFDD_CACHE_DIR=str(home / "cache"),
               PYTHONPATH=str(REPO) + os.pathsep + env.get("PYTHONPATH", ""))
    proc = subprocess.run(["bash", "-e", "-c", script], cwd=home, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return home / "ema-work", proc


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def test_studies_diagnose_as_the_page_says(walked):
    work, _ = walked
    model = {"path": str((work / "ema.py").resolve()),
             "sha256": hashlib.sha256((work / "ema.py").read_bytes()).hexdigest()}
    expected = {"fault-free": ("none", "WR 000 / VF 000"),
                "encoder": ("encoder", "WR 110 / VF 110"),
                "current": ("current", "WR 101 / VF 100"),
                "winding": ("winding", "WR 111 / VF 000"),
                "friction": ("friction", "WR 000 / VF 111")}
    for folder, (diagnosis, flags) in expected.items():
        res = _json(work / "out" / folder / "result.json")
        assert (res["diagnosis"], res["signature_text"]) == (diagnosis, flags), folder
        assert res["model"] == "ema" and res["model_file"] == model
        assert res["constants_file"] is None
    res = _json(work / "out" / "winding" / "result.json")
    assert res["isolation_time_s"] == pytest.approx(0.0792, abs=0.002)
    # the estimates the page quotes, against the truth's R after the step (1.6 x 1.2 ohm)
    for est, value in (("E1", 1.92), ("E2", 1.92), ("E3", 2.06)):
        assert res["estimates"][est]["winding"] == pytest.approx(value, abs=0.01), est
    assert _json(work / "out" / "replay" / "result.json")["diagnosis"] == "encoder"


def test_calibrated_runs_name_their_constants(walked):
    work, _ = walked
    cal = work / "out" / "cal" / "constants.toml"
    ident = {"path": str(cal.resolve()), "sha256": hashlib.sha256(cal.read_bytes()).hexdigest()}
    res = _json(work / "out" / "winding-cal" / "result.json")
    assert res["diagnosis"] == "winding" and res["constants_file"] == ident
    assert res["model_file"]["path"] == str((work / "ema.py").resolve())
    assert _json(work / "out" / "replay-cal" / "result.json")["constants_file"] == ident
    obs = _json(work / "out" / "obs-cal" / "report.json")
    assert obs["constants_file"] == ident
    assert obs["model_file"]["path"] == str((work / "ema.py").resolve())
    # the study's plant is the model's: the spring fits to its nominal 20 N*m/rad
    assert re.search(r"\[constants\.k_s\]\nvalue = 20\.0\d*", cal.read_text())


def test_first_tuning_and_healthy_baseline_as_the_page_says(walked):
    import tomllib
    work, _ = walked
    first = tomllib.loads((work / "ema-first.toml").read_text())
    assert first["residuals"]["threshold"] == pytest.approx({"R": 0.3, "b": 0.75}, abs=0.01)
    assert {p: sorted(e) for p, e in first["residuals"]["quiet"].items()} == {
        "R": ["E2", "E3"], "b": ["E2", "E3"]}
    # the nominal plant's recording: the baselines the page quotes, against the datasheet's
    rep = _json(work / "out" / "cal-baseline" / "report.json")
    assert rep["accepted"] is True
    R, b = rep["fitted"]["R_nom"], rep["fitted"]["b_nom"]
    assert R["interval95"][0] <= 1.2 <= R["interval95"][1]
    assert R["value"] == pytest.approx(1.20011, abs=5e-5) and R["std"] < 1e-4
    assert b["value"] == pytest.approx(0.79974, abs=5e-5) and b["std"] < 1e-4
    assert abs(b["value"] / 0.8 - 1) < 0.001          # 0.03 % here: the page's "bias of the fit"


def test_observability_analyses_the_scenarios_operating_point(walked):
    work, _ = walked
    r = _json(work / "out" / "obs" / "report.json")
    assert r["command"] == {"offset": 5.0, "amplitude": 20.0, "omega_rad_s": 12.0, "unit": "deg"}
    assert r["run_s"] == pytest.approx(0.6)
    assert r["scenario"]["name"] == "ema-observability"
    assert all(e["observable"] for e in r["estimators"].values())
    assert all(r["isolable"].values())
    assert r["range_state"]["name"] == "theta" and r["range_state"]["display_unit"] == "deg"
    md = (work / "out" / "obs" / "report.md").read_text()
    assert "theta range [deg]" in md and "x range [mm]" not in md
    assert "`ema-bank.toml`" in md
    # the sweep is around the scenario's command: 0.2 .. 2 x its amplitude, 1/3 .. 4 x omega
    amps = sorted({s["command"]["amplitude"] for s in r["sweep"]})
    assert amps == pytest.approx([4.0, 10.0, 20.0, 40.0])


def test_campaigns_and_exports(walked):
    work, _ = walked
    for folder, constants in (("campaign", False), ("campaign-cal", True)):
        s = _json(work / "out" / folder / "summary.json")
        assert s["runs"]["total"] == 16
        assert s["model_file"]["path"] == str((work / "ema.py").resolve())
        assert (s["constants_file"] is not None) == constants
        v = s["verdict"]["all"]["threshold"]
        assert v["correct_isolation"] == 1.0 and v["false_alarms"] == 0
    for folder, constants in (("c", False), ("c-cal", True)):
        e = _json(work / "out" / folder / "export.json")
        assert e["model"] == "ema" and e["model_file"]["path"] == str((work / "ema.py").resolve())
        assert (e["constants_file"] is not None) == constants
        rows = {c["name"]: c for c in e["conformance"]}
        assert rows["fault-free"]["diagnosis"] == "none"
        assert rows["encoder-zero"]["diagnosis"] == "encoder"


def test_nothing_was_written_outside_the_folder_and_the_cache(walked):
    work, _ = walked
    assert not (REPO / "generated" / "ema").exists()
    assert not (REPO / "generated" / "ema_truth").exists()
    cache = work.parent / "cache" / "variants"
    assert sorted(p.name.split("-")[0] for p in cache.iterdir() if not p.name.startswith("."))
