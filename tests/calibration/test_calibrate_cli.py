"""``ehafdd calibrate``: outputs, refusals (exit 2), a faulty recording rejected (exit 1), and
``--constants`` on the other verbs (the variant is generated into the cache, results name it)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study
from runtime.io.tomlio import read_toml


REPO = Path(__file__).resolve().parents[2]


def _record(tmp: Path, name: str, seed=7, duration=0.5, command=(0.3, 1.0, 25.0), fault=None,
            plant=None) -> Path:
    data = {"name": name, "duration_s": duration, "seed": seed,
            "command": {"offset_deg": command[0], "amplitude_deg": command[1],
                        "omega_rad_s": command[2]}}
    if fault:
        data["fault"] = [fault]
    if plant:
        data["plant"] = plant
    run_study(parse_scenario(data, name), tmp / name, figures=False, bank=Bank("eha"))
    return tmp / name / "recording.csv"


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    return {"good": _record(tmp, "good", plant={"A": {"rel": 0.01}, "beq": {"rel": -0.1}}),
            "valid": _record(tmp, "valid", seed=8, command=(0.5, 0.5, 18.0),
                             plant={"A": {"rel": 0.01}, "beq": {"rel": -0.1}}),
            "short": _record(tmp, "short", duration=0.05),
            "still": _record(tmp, "still", command=(0.0, 0.0, 1.0)),
            "fault": _record(tmp, "fault", fault={"target": "bulk_modulus", "mode": "step",
                                                  "start_s": 0.15, "scale": 0.3})}


def test_calibrate_writes_constants_and_reports(recordings, tmp_path, cli):
    out = tmp_path / "cal"
    cache = tmp_path / "cache"
    p = cli(["calibrate", str(recordings["good"]), "--out", str(out), "--validate",
                 str(recordings["valid"])], EHAFDD_CACHE_DIR=str(cache))
    assert p.returncode == 0, p.stderr
    const = read_toml(out / "constants.toml", ValueError)
    assert const["calibration"]["model"] == "eha" and const["calibration"]["accepted"]
    sha = hashlib.sha256(recordings["good"].read_bytes()).hexdigest()
    assert [r["sha256"] for r in const["calibration"]["recording"]][0] == sha
    A, beq = const["constants"]["A"], const["constants"]["beq"]
    # the plant's A +1 %, beq -10 % are found, and the interval is around the value
    assert A["value"] == pytest.approx(4.5e-3 * 1.01, rel=3e-3)
    assert beq["value"] == pytest.approx(6e4 * 0.9, rel=0.02)
    assert A["interval95"][0] < A["value"] < A["interval95"][1]
    assert A["std"] > 0 and "Ksd_nom" in const["held"] and "beta_nom" in const["held"]
    rep = json.loads((out / "report.json").read_text())
    assert rep["accepted"] and (out / "calibration.png").stat().st_size > 10_000
    assert set(rep["fit_pct"]) == {str(recordings["good"]), str(recordings["valid"])}
    assert min(rep["fit_pct"][str(recordings["valid"])].values()) > 98
    names = rep["correlation"]["names"]
    assert len(rep["correlation"]["matrix"]) == len(names) and "A" in names
    assert any("beta_nom" in s["constants"] or "Ksd_nom" in s["constants"]
               for s in rep["symmetries"])
    md = (out / "report.md").read_text()
    assert "## Symmetries" in md and "calibration.png" in md

    # --constants on diagnose: the variant lives in the cache, result.json names the file
    diag = tmp_path / "diag"
    p = cli(["diagnose", str(recordings["valid"]), "--out", str(diag), "--no-figures",
                 "--constants", str(out / "constants.toml")], EHAFDD_CACHE_DIR=str(cache))
    assert p.returncode == 0, p.stderr
    res = json.loads((diag / "result.json").read_text())
    assert res["diagnosis"] == "none" and res["model"] == "eha"
    assert res["constants_file"]["sha256"] == hashlib.sha256(
        (out / "constants.toml").read_bytes()).hexdigest()
    variants = list((cache / "variants").glob("eha-*/eha/manifest.json"))
    assert len(variants) == 1
    man = json.loads(variants[0].read_text())
    assert {c["name"]: c["value"] for c in man["constants"]}["A"] == A["value"]
    assert not list((REPO / "generated").glob("eha-*"))


@pytest.mark.parametrize("case, args, message", [
    ("short", [], "long; calibration needs at least"),
    ("still", [], "does not excite the actuator. Record a moving command"),
    ("good", ["--fit", "A,Foo"], "has no constant 'Foo'"),
    ("good", ["--fit", "lT"], "'lT' is not declared calibratable"),
])
def test_calibrate_refuses(recordings, tmp_path, case, args, message, cli):
    p = cli(["calibrate", str(recordings[case]), "--out", str(tmp_path / "o"), *args])
    assert p.returncode == 2, p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o" / "constants.toml").exists()


def test_a_recording_with_a_fault_is_not_accepted(recordings, tmp_path, cli):
    """The bulk-modulus fault at 0.15 s: the best compromise fit pins A at its lower bound
    (0.0036 m^2): refused as a unit that may already be faulty, exit 2, no constants file."""
    out = tmp_path / "cal"
    p = cli(["calibrate", str(recordings["fault"]), "--out", str(out), "--no-figures"])
    assert p.returncode == 2, p.stderr
    assert "the fit puts A = 0.0036" in p.stderr and "lower edge of its plausibility range " \
        "[0.0036, 0.005625] m^2: the unit may already be faulty" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (out / "constants.toml").exists() and not (out / "constants.rejected.toml").exists()
    # a constants file calibrate did not accept (a fit with warnings) is refused by the verbs
    rejected = tmp_path / "constants.rejected.toml"
    rejected.write_text('[calibration]\nmodel = "eha"\naccepted = false\n\n'
                        '[constants.A]\nvalue = 4.5e-3\n')
    p = cli(["study", str(REPO / "examples/paper/fault-free.toml"), "--out",
                 str(tmp_path / "s"), "--no-figures", "--constants", str(rejected)])
    assert p.returncode == 2 and "was not accepted" in p.stderr
