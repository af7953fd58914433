"""The drift-tolerant bank configuration (``examples/banks/eha_flow-drift.toml``, issue 14):
thresholds per estimator, flags switched off (``inf``) and the D-matrix restricted to the flags
left -- against the paper's bank and ``eha_flow``'s declared tuning on plants that drifted from
the model, and on the paper's nominal plant."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from runtime.contract.loader import load_manifest
from runtime.engine.bank import Bank
from runtime.errors import ConfigError
from runtime.fdi.diagnosis import dmatrix_from_manifest, isolate, restrict
from runtime.io.config import load_config, parse_config
from runtime.io.tomlio import read_toml
from test_flow_gain import BETA_STEP, LVDT_ZERO, diagnose

DRIFT_BANK = Path(__file__).resolve().parents[2] / "examples" / "banks" / "eha_flow-drift.toml"
PAPER_CASES = [([], "none"), (LVDT_ZERO, "lvdt"),
               ([{"target": "pressure", "mode": "zero", "start_s": 0.3}], "pressure"),
               ([{"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 2.25}],
                "flex_seal"),
               (BETA_STEP, "bulk_modulus")]


@pytest.fixture(scope="module")
def tolerant():
    return Bank("eha_flow", str(DRIFT_BANK))


def test_the_file_gives_one_threshold_per_estimator_and_switches_flags_off():
    man = load_manifest("eha_flow", verify=False)
    rc = load_config(man, DRIFT_BANK).residuals
    m = rc.threshold_matrix(["Ksd", "beta", "kq"], ["E1", "E2", "E3"])
    np.testing.assert_array_equal(m, [[0.5, 0.6, math.inf], [math.inf, 0.6, math.inf],
                                      [0.1, 0.1, math.inf]])
    assert rc.threshold == {"Ksd": 0.5, "beta": 0.6, "kq": 0.1}   # the smallest: the scale
    dm = restrict(dmatrix_from_manifest(man), rc.active_flags(["Ksd", "beta", "kq"],
                                                              ["E1", "E2", "E3"]))
    # the manifest's rows, less the flags switched off (columns FS1..3 BM1..3 FG1..3)
    assert dm.format_row(dm.row("lvdt")) == "FS 110 / BM 010 / FG 110"
    assert dm.format_row(dm.row("pressure")) == "FS 100 / BM 000 / FG 100"
    assert dm.format_row(dm.row("bulk_modulus")) == "FS 000 / BM 010 / FG 000"
    assert dm.voiced().tolist() == [True, True, False]       # E3 raises no flag
    # isolation on the flags left: a pressure fault is E1 alone (E3 cannot speak), with or
    # without E1's flow-gain flag; the paper's rules otherwise
    sig = lambda fs, bm, fg: [int(c) for c in fs + bm + fg]   # noqa: E731
    assert isolate(dm, sig("100", "000", "000")) == "pressure"
    assert isolate(dm, sig("100", "000", "100")) == "pressure"
    assert isolate(dm, sig("110", "000", "000")) == "flex_seal"
    assert isolate(dm, sig("110", "010", "110")) == "lvdt"
    assert isolate(dm, sig("000", "010", "000")) == "bulk_modulus"
    assert isolate(dm, sig("000", "000", "110")) == "flow_gain"
    assert isolate(dm, sig("111", "111", "111")) != "none"          # switched-off flags ignored
    assert isolate(dm, sig("001", "101", "001")) == "none"
    # the unrestricted D-matrix (every flag on) is the manifest's: the paper's rows isolate
    full = dmatrix_from_manifest(man)
    assert restrict(full, np.ones(9, bool)) is full
    assert isolate(full, sig("000", "111", "000")) == "bulk_modulus"
    assert isolate(full, sig("000", "110", "000")) != "bulk_modulus"


@pytest.mark.parametrize("threshold, message", [
    ({"beta": {"E1": 0.5, "E2": 0.5}}, r"beta: expected one threshold per estimator .*missing E3"),
    ({"beta": {"E1": 0.5, "E2": 0.5, "E3": 0.5, "E4": 1}}, r"unknown E4"),
    ({"beta": {"E1": 0.5, "E2": -1, "E3": 0.5}}, r"beta.E2: expected a positive number or inf"),
    ({"beta": {"E1": math.inf, "E2": math.inf, "E3": math.inf}},
     r"switched off, bulk_modulus raises no flag"),
    ({"Ksd": {"E1": math.inf, "E2": 0.5, "E3": math.inf},
      "beta": {"E1": math.inf, "E2": 0.5, "E3": math.inf},
      "kq": {"E1": math.inf, "E2": 0.1, "E3": math.inf}},
     r"switched off, pressure raises no flag"),                 # E2 does not use the pressure
    ({"Ksd": {"E1": 0.5, "E2": math.inf, "E3": math.inf},
      "beta": {"E1": 0.5, "E2": math.inf, "E3": math.inf},
      "kq": {"E1": 0.1, "E2": math.inf, "E3": math.inf}},
     r"lvdt and pressure raise the same flags"),                # E1 alone cannot tell them
])
def test_a_threshold_table_that_cannot_diagnose_is_refused(threshold, message):
    man = load_manifest("eha_flow", verify=False)
    with pytest.raises(ConfigError, match=message):
        parse_config({"residuals": {"threshold": threshold}}, man, "b.toml")


@pytest.mark.parametrize("plant", [{"C2g": 1.2}, {"C1g": 0.98, "C2g": 1.2},
                                   {"C1g": 1.02, "C2g": 0.8}, {"C1g": 0.98}])
def test_drifted_plants_where_the_paper_bank_false_alarms(banks, tolerant, plant):
    """A fault-free plant whose flow gain and leakage drifted (the fleet's day-to-day range, no
    calibration): the paper's bank and eha_flow's declared tuning raise a diagnosis, the
    tolerant configuration does not, and still isolates a beta step and a lost LVDT there."""
    assert diagnose(banks("eha"), "eha_truth", [], 3, **plant)[0] != "none"
    assert diagnose(banks("eha_flow"), "eha_truth", [], 3, **plant)[0] != "none"
    assert diagnose(tolerant, "eha_truth", [], 3, **plant)[0] == "none"
    assert diagnose(tolerant, "eha_truth", BETA_STEP, 3, **plant)[0] == "bulk_modulus"
    assert diagnose(tolerant, "eha_truth", LVDT_ZERO, 3, **plant)[0] == "lvdt"


def test_the_paper_cases_on_the_nominal_plant(tmp_path, tolerant):
    """The tolerant configuration isolates the paper's four faults on the paper's plant, with
    the flags it raises (E3 none, E1 no beta) and the delays docs/robustness.md reports."""
    from runtime.io.scenario import parse_scenario
    from runtime.studies.study import run_study
    for seed, (faults, expected) in enumerate(PAPER_CASES, start=1):
        sc = parse_scenario({"name": f"c{seed}", "duration_s": 0.5, "seed": seed,
                             "model": "eha_flow", "fault": faults}, "c")
        res = run_study(sc, tmp_path / f"c{seed}", figures=False, recording=False,
                        bank=tolerant)
        assert res["diagnosis"] == expected, (expected, res["signature_text"])
        assert not res["false_alarm"]
        assert res["signature"]["BM"][0] == 0 and res["signature"]["FS"][2] == 0
        if expected == "bulk_modulus":            # no wait for E3: isolated within 60 ms
            assert res["signature_text"] == "FS 000 / BM 010 / FG 000"
            assert res["isolation_time_s"] < 0.06
        assert res["thresholds_rel_per_estimator"]["bulk_modulus"] == {"E1": None, "E2": 0.6,
                                                                       "E3": None}


def test_the_shipped_file_is_eha_flows_tuning_apart_from_the_residuals():
    """Only the flags differ from the declared tuning: the comparison is of thresholds, not of
    filters."""
    declared = dict(load_manifest("eha_flow", verify=False)["default_config"])
    mine = read_toml(DRIFT_BANK, ConfigError)
    assert mine["filter"] == declared["filter"]
    assert mine["residuals"]["threshold"] != declared["residuals"]["threshold"]


def test_the_model_side_isolability_of_the_flags_left_agrees():
    """modelgen's signature matrix without the switched-off flags (what ``ehafdd observability
    --config`` reports) equals the runtime's restricted D-matrix, and keeps all five faults
    isolable; E1 alone would not."""
    from modelgen.analysis import isolability as iso
    from modelgen.models import get_model
    man = load_manifest("eha_flow", verify=False)
    cfg = load_config(man, DRIFT_BANK)
    assert cfg.flags_off == ("FS3", "BM1", "BM3", "FG3")
    sig = iso.without_flags(iso.fault_signature_matrix(get_model("eha_flow")),
                            cfg.as_arrays()["flags_off"])
    dm = Bank("eha_flow", str(DRIFT_BANK)).dmatrix()
    assert [list(r) for r in sig.matrix] == dm.matrix.tolist()
    assert all(iso.isolability(sig)["isolable"].values())
    e1 = iso.without_flags(iso.fault_signature_matrix(get_model("eha_flow")),
                           [f for f in sig.flags if not f.endswith("1")])
    assert ["lvdt", "pressure"] in iso.isolability(e1)["not_isolable_pairs"]


VALVE2_BANK = DRIFT_BANK.with_name("eha_flow_valve2-drift.toml")


def test_the_second_order_valve_variant_is_the_same_configuration():
    """``eha_flow_valve2-drift.toml`` (for the fleet calibrated with the second-order valve) is
    ``eha_flow-drift.toml`` for the other model: the same flags, and the same tuning but the
    flow gain's initial std (0.02: with 0.05 E1 left for kq 2, beta 0.02 on nominal-plant
    seeds 2 and 3, which the next test runs)."""
    a, b = read_toml(DRIFT_BANK, ConfigError), read_toml(VALVE2_BANK, ConfigError)
    declared = dict(load_manifest("eha_flow_valve2", verify=False)["default_config"])
    assert b["filter"] == declared["filter"]          # the model's declared tuning
    assert (a.pop("model"), b.pop("model")) == ("eha_flow", "eha_flow_valve2")
    assert (a["filter"]["p0_std"].pop("kq"), b["filter"]["p0_std"].pop("kq")) == (0.05, 0.02)
    assert a == b


def test_the_second_order_valve_variant_on_the_nominal_plant(tmp_path):
    """``eha_flow_valve2`` with the tolerant flags isolates the paper's four faults on the
    paper's plant (whose valve is the first-order lag its nominal valve approximates), with no
    false alarm (seeds 2 and 3 false-alarmed with the flow gain's initial std at 0.05)."""
    from runtime.io.scenario import parse_scenario
    from runtime.studies.study import run_study
    bank = Bank("eha_flow_valve2", str(VALVE2_BANK))
    for seed, (faults, expected) in enumerate(PAPER_CASES, start=1):
        sc = parse_scenario({"name": f"v{seed}", "duration_s": 0.5, "seed": seed,
                             "model": "eha_flow_valve2", "fault": faults}, "v")
        res = run_study(sc, tmp_path / f"v{seed}", figures=False, recording=False, bank=bank)
        assert res["diagnosis"] == expected, (expected, res["signature_text"])
        assert not res["false_alarm"]
