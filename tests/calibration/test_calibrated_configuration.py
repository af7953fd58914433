"""A calibration names what it was made for -- the model (or its file), the bank configuration,
the sample period -- and ``--constants FILE`` alone then runs that configuration on every
command: the same result as naming it all, said on stderr; what is given explicitly wins; a
configuration file changed since is used and named."""

from __future__ import annotations

import json
import shutil

import pytest

from runtime.cli import main

from cli_support import REPO

DRIFT = REPO / "examples" / "banks" / "eha_flow-drift.toml"
PAPER = REPO / "examples" / "paper"


def _result(folder):
    res = json.loads((folder / "result.json").read_text())
    for key in ("wall_time_s", "figures", "report_html", "recording", "timing"):
        res.pop(key, None)
    return res


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """eha_flow calibrated, with the drift-tolerant bank, on a fault-free recording."""
    d = tmp_path_factory.mktemp("made_for")
    bank = d / "drift.toml"
    shutil.copy(DRIFT, bank)
    assert main(["study", str(PAPER / "fault-free.toml"), "--model", "eha_flow", "--out",
                 str(d / "ff"), "--no-figures", "--no-html"]) == 0
    assert main(["calibrate", str(d / "ff" / "recording.csv"), "--model", "eha_flow",
                 "--config", str(bank), "--out", str(d / "cal"), "--no-figures"]) == 0
    return d, bank, d / "cal" / "constants.toml"


def test_the_constants_file_names_its_model_and_bank(calibrated):
    from ehafdd.contract import cache_root  # noqa: F401  (the package is importable)
    import hashlib
    import tomllib
    d, bank, constants = calibrated
    cal = tomllib.loads(constants.read_text())["calibration"]
    assert cal["model"] == "eha_flow" and cal["accepted"] is True
    assert cal["bank"] == str(bank.resolve())
    assert cal["bank_sha256"] == hashlib.sha256(bank.read_bytes()).hexdigest()
    assert "sample_period" not in cal and "model_file" not in cal
    report = json.loads((d / "cal" / "report.json").read_text())
    assert report["made_for"]["bank"]["path"] == str(bank.resolve())


def test_constants_alone_run_what_they_were_calibrated_for(calibrated, capsys):
    d, bank, constants = calibrated
    rec = str(d / "ff" / "recording.csv")
    capsys.readouterr()
    assert main(["diagnose", rec, "--constants", str(constants), "--out", str(d / "alone"),
                 "--no-figures", "--no-html"]) == 0
    err = capsys.readouterr().err
    assert f"as calibrated, model eha_flow, bank configuration {bank.resolve()}" in err
    assert main(["diagnose", rec, "--model", "eha_flow", "--config", str(bank), "--constants",
                 str(constants), "--out", str(d / "named"), "--no-figures", "--no-html"]) == 0
    alone, named = _result(d / "alone"), _result(d / "named")
    assert alone["model"] == "eha_flow" and alone["constants_file"]["path"] == str(constants.resolve())
    assert alone["config"] == str(bank.resolve())
    named["config"] = str(bank.resolve())            # given as typed, the same file
    assert alone == named
    # a study of a scenario written for eha runs the calibrated model, not the scenario's
    assert main(["study", str(PAPER / "lvdt-failure.toml"), "--constants", str(constants),
                 "--out", str(d / "study"), "--no-figures", "--no-html"]) == 0
    res = _result(d / "study")
    assert res["model"] == "eha_flow" and res["diagnosis"] == "lvdt"
    assert res["config"] == str(bank.resolve())


def test_what_is_given_wins_and_a_changed_bank_is_named(calibrated, capsys, tmp_path):
    d, bank, constants = calibrated
    rec = str(d / "ff" / "recording.csv")
    capsys.readouterr()
    # the model's own tuning given explicitly: not replaced by the calibrated bank
    assert main(["diagnose", rec, "--model", "eha_flow", "--constants", str(constants),
                 "--config", str(REPO / "modelgen" / "models" / "configs" / "eha_flow.toml"),
                 "--out", str(tmp_path / "own"), "--no-figures", "--no-html"]) == 0
    assert "as calibrated" not in capsys.readouterr().err
    assert _result(tmp_path / "own")["config"].endswith("eha_flow.toml")
    # another model than the calibrated one: refused, exit 2, naming both
    assert main(["diagnose", rec, "--model", "eha", "--constants", str(constants), "--out",
                 str(tmp_path / "other"), "--no-figures", "--no-html"]) == 2
    assert "calibrated for model 'eha_flow', not 'eha'" in capsys.readouterr().err
    # the bank file edited after the calibration: still run, and named
    changed = tmp_path / "cal"
    shutil.copytree(d / "cal", changed)
    copy = tmp_path / "drift-edited.toml"
    shutil.copy(bank, copy)
    text = (changed / "constants.toml").read_text().replace(str(bank.resolve()), str(copy))
    (changed / "constants.toml").write_text(text)
    copy.write_text(copy.read_text() + "\n# edited\n")
    assert main(["diagnose", rec, "--constants", str(changed / "constants.toml"), "--out",
                 str(tmp_path / "edited"), "--no-figures", "--no-html"]) == 0
    err = capsys.readouterr().err
    assert f"warning: {copy} changed (or is gone) since these constants were calibrated" in err


def test_a_bank_for_another_model_is_refused_at_calibration(calibrated, tmp_path, capsys):
    d, bank, _ = calibrated
    # eha has no flow-gain estimate: the eha_flow bank does not fit it
    rc = main(["calibrate", str(d / "ff" / "recording.csv"), "--model", "eha", "--config",
               str(bank), "--out", str(tmp_path / "cal"), "--no-figures"])
    assert rc == 2
    assert "drift.toml" in capsys.readouterr().err
    assert not (tmp_path / "cal" / "constants.toml").exists()
