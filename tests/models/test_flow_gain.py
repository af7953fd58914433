"""``eha_flow``: the valve flow gain as a third random walk, against the paper's bank on plants
whose flow gain differs from the model's (the constant the robustness report says the paper's bank
cannot afford to get wrong)."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.engine.truth import Truth
from runtime.io.scenario import parse_scenario
from runtime.studies.study import simulate, verdict

BETA_STEP = [{"target": "bulk_modulus", "mode": "step", "start_s": 0.15, "scale": 1 / 7}]
LVDT_ZERO = [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]


def diagnose(bank, truth_name: str, faults: list, seed: int, **plant) -> tuple[str, list]:
    """A 0.5 s study on a truth whose constants differ from the model's by the factors given."""
    truth = Truth(truth_name)
    for name, factor in plant.items():
        truth.p[truth.constant_names.index(name)] *= factor
    sc = parse_scenario({"name": "s", "duration_s": 0.5, "seed": seed, "model": bank.model,
                         "fault": faults}, "s")
    data = simulate(sc, bank, truth)
    return verdict(bank, data).diagnosis, data.evaluation.signature.tolist()


def test_the_five_paper_cases_with_the_flow_gain_bank(study):
    cases = [([], "none"), (LVDT_ZERO, "lvdt"),
             ([{"target": "pressure", "mode": "zero", "start_s": 0.3}], "pressure"),
             ([{"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 2.25}], "flex_seal"),
             (BETA_STEP, "bulk_modulus")]
    for seed, (faults, expected) in enumerate(cases, start=1):
        res = study("eha_flow", f"case{seed}", faults, seed=seed)
        assert res["diagnosis"] == expected, (expected, res["signature_text"])
        assert not res["false_alarm"] or expected != "none"
    assert set(res["signature"]) == {"FS", "BM", "FG"}


@pytest.mark.parametrize("c1g", [1.01, 1.02])
def test_a_flow_gain_off_by_one_or_two_percent(banks, c1g):
    """The paper's bank raises a false alarm on a fault-free plant whose C1g is 1-2 % higher; the
    flow-gain bank does not, follows the plant's flow gain in E1 and E2 (kq ~ c1g; E3 does not
    estimate it), and still isolates the paper's faults on it.  (A lower flow gain still moves
    E3's weakly seen beta: docs/robustness.md.)"""
    paper, flow = banks("eha"), banks("eha_flow")
    assert diagnose(paper, "eha_truth", [], 3, C1g=c1g)[0] != "none"
    assert diagnose(flow, "eha_truth", [], 3, C1g=c1g)[0] == "none"
    assert diagnose(flow, "eha_truth", BETA_STEP, 3, C1g=c1g)[0] == "bulk_modulus"
    assert diagnose(flow, "eha_truth", LVDT_ZERO, 3, C1g=c1g)[0] == "lvdt"
    truth = Truth("eha_truth")
    truth.p[truth.constant_names.index("C1g")] *= c1g
    sc = parse_scenario({"name": "s", "duration_s": 0.5, "seed": 3, "model": "eha_flow"}, "s")
    data = simulate(sc, flow, truth)
    kq = flow.state_names.index("kq")
    final = data.estimates[data.t >= 0.45][:, :, kq].mean(axis=0)
    np.testing.assert_allclose(final[:2], c1g, atol=0.006)      # E1's and E2's kq
    assert final[2] == pytest.approx(1.0, abs=1e-3)              # E3 holds it
