"""Tuning belongs to the model: a model derived from a shipped one keeps the tuning it was
derived from, and a model with none is warned about at ``generate``.

The reference is the shipped ``eha`` itself: a copy built with ``make_eha`` under another name,
with its faults and flags renamed (``dataclasses.replace``), must diagnose the paper's
LVDT-failure recording as ``eha`` does (``lvdt``); the same copy with its tuning removed runs
the parser's defaults (random walks that never move) and does not.
"""

from __future__ import annotations

import json

import pytest

from modelgen.models import get_model
from modelgen.models.eha import make_eha
from runtime.cli import main

from cli_support import REPO as ROOT

MODEL = """
import dataclasses
from modelgen.models.eha import make_eha

FAULTS = {{"flex_seal": ("seal", "SL"), "bulk_modulus": ("oil", "OL")}}


def model():
    base = make_eha("eha_renamed")
    params = tuple(dataclasses.replace(p, fault=FAULTS[p.fault][0], flag=FAULTS[p.fault][1])
                   for p in base.parameters)
    spec = dataclasses.replace(base, parameters=params)
    return {tail}
"""


def test_make_eha_carries_its_familys_tuning():
    shipped = get_model("eha").tuning
    derived = make_eha("eha_renamed").tuning
    assert derived == {k: v for k, v in shipped.items() if k != "model"}
    assert derived["residuals"]["threshold"] == {"Ksd": 0.2, "beta": 0.35}
    assert make_eha("x", valve="second_order").tuning == {
        k: v for k, v in get_model("eha_valve2").tuning.items() if k != "model"}
    assert make_eha("eha").tuning == shipped           # a shipped name: its own file


@pytest.fixture(scope="module")
def lvdt_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("lvdt")
    assert main(["study", str(ROOT / "examples" / "paper" / "lvdt-failure.toml"), "--out",
                 str(out / "study"), "--no-figures"]) == 0
    return out / "study" / "recording.csv"


def _diagnose(tmp_path, lvdt_recording, tail, capsys):
    f = tmp_path / "eha_renamed.py"
    f.write_text(MODEL.format(tail=tail))
    assert main(["generate", "--model", str(f)]) == 0
    warned = capsys.readouterr().err
    assert main(["diagnose", str(lvdt_recording), "--model", str(f), "--out",
                 str(tmp_path / "d"), "--no-figures"]) == 0
    capsys.readouterr()
    return json.loads((tmp_path / "d" / "result.json").read_text()), warned


def test_a_renamed_eha_keeps_its_tuning_and_finds_the_lvdt(tmp_path, lvdt_recording, capsys):
    res, warned = _diagnose(tmp_path, lvdt_recording, "spec", capsys)
    assert "declares no tuning" not in warned
    assert res["model"] == "eha_renamed"
    assert res["diagnosis"] == "lvdt"
    assert res["signature_text"] == "SL 110 / OL 110"
    assert res["model_file"]["path"] == str((tmp_path / "eha_renamed.py").resolve())


def test_without_tuning_generate_names_the_defaults(tmp_path, lvdt_recording, capsys):
    res, warned = _diagnose(tmp_path, lvdt_recording, "dataclasses.replace(spec, tuning={})",
                            capsys)
    assert ("eha_renamed: declares no tuning (ModelSpec.tuning) and derives from no shipped "
            "model: its bank runs with the defaults, q_rate 0 for every state (the random walks "
            "Ksd, beta never move") in warned
    assert "thresholds 0.3" in warned
    assert res["diagnosis"] != "lvdt"           # what the silent default did
