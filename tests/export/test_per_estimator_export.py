"""The exported FDD with thresholds per estimator and flags switched off (``inf``): the bank for
hours of fault-free operation (``examples/banks/eha-long-runs.toml``) and the drift-tolerant
``eha_flow`` bank (``examples/banks/eha_flow-drift.toml``) give, in C, what the runtime's replay
gives -- diagnosis, signature, first alarm and every flag rise and fall -- on the paper's faults
and on sensor faults, and the package states the thresholds it was built with."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from runtime.engine.bank import Bank
from runtime.export import export_package
from runtime.export.conformance import runtime_outputs
from runtime.io.scenario import parse_scenario
from test_export import _cmd, _compare, _replay, _simulate

REPO = Path(__file__).resolve().parents[2]
BANKS = REPO / "examples" / "banks"
CASES = [
    {"name": "fault-free"},
    {"name": "lvdt-zero", "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]},
    {"name": "pressure-zero", "fault": [{"target": "pressure", "mode": "zero", "start_s": 0.3}]},
    {"name": "flex-seal", "fault": [{"target": "flex_seal", "mode": "step", "start_s": 0.15,
                                     "scale": 2.25}]},
    {"name": "bulk-modulus", "fault": [{"target": "bulk_modulus", "mode": "step",
                                        "start_s": 0.15, "scale": 1 / 7}]},
    {"name": "pressure-dropout", "fault": [{"target": "pressure", "mode": "dropout",
                                            "start_s": 0.2, "end_s": 0.3}]},
]
PACKAGES = {"long-double": ("eha", "double", BANKS / "eha-long-runs.toml"),
            "long-float": ("eha", "float", BANKS / "eha-long-runs.toml"),
            "flow-drift": ("eha_flow", "double", BANKS / "eha_flow-drift.toml")}


@pytest.fixture(scope="module")
def built(tmp_path_factory, needs_cc):
    """key -> (package folder, replay prefix, bank, {case: (csv, fault start)})."""
    root = tmp_path_factory.mktemp("per-estimator")
    out = {}
    for key, (model, precision, config) in PACKAGES.items():
        pkg = root / key
        export_package(pkg, model, precision, str(config), conformance=False, measure=False)
        _cmd(["make", "-s", f"CC={needs_cc}"], cwd=pkg)
        prefix = model if precision == "double" else f"{model}_f32"
        bank = Bank(prefix, str(config))
        recs = {}
        for i, case in enumerate(CASES):
            sc = parse_scenario(dict(case, duration_s=0.5, seed=70 + i, model=model))
            recs[sc.name] = _simulate(bank, sc, root / f"{key}-{sc.name}.csv")
        out[key] = (pkg, prefix, bank, recs)
    return out


@pytest.mark.codegen
@pytest.mark.parametrize("key", sorted(PACKAGES))
def test_the_package_diagnoses_as_the_runtime(key, built):
    pkg, prefix, bank, recs = built[key]
    precision = PACKAGES[key][1]
    names = json.loads((pkg / "export.json").read_text())["flag_names"]
    seen = {}
    for name, (csv, start) in recs.items():
        res = runtime_outputs(bank, csv)
        c = _replay(pkg, prefix, csv, start)
        _compare(c, res, start, precision, names)
        seen[name] = c["diagnosis"]
    # the faults are found with the flags left (E3's beta off, and E3 silent in eha_flow's)
    assert seen["fault-free"] == "none"
    assert seen["lvdt-zero"] == "lvdt" and seen["flex-seal"] == "flex_seal"
    assert seen["bulk-modulus"] == "bulk_modulus" and seen["pressure-zero"] == "pressure"


@pytest.mark.codegen
def test_the_package_states_its_thresholds(built):
    pkg = built["long-double"][0]
    summary = json.loads((pkg / "export.json").read_text())
    assert summary["thresholds_rel"] == {"Ksd": 0.2, "beta": {"E1": 0.35, "E2": 0.5, "E3": None}}
    readme = (pkg / "README.md").read_text()
    assert "Ksd 0.2, beta E1 0.35 / E2 0.5 / E3 off" in readme
    src = (pkg / "src" / "eha_fdd.c").read_text()
    assert "FL_THR[3 * 2] = {0.2, 0.35, 0.2, 0.5, 0.2, INFINITY};" in src
