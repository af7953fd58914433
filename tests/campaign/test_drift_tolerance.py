"""The robustness report's tolerances checked by simulation, and the check against campaigns.

References independent of the check's code: a campaign (other noise seeds, its own planning and
evaluation) whose plant drifts uniformly in the checked constant -- its runs below the simulated
tolerance raise no false alarm and those well above it do; the first-order formula
``(threshold - |b0|) / |S|`` recomputed by hand from the report's own sensitivities for a flag
switched off; and the report merged by hand.
"""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from modelgen.analysis import identifiability as idf
from modelgen.analysis import robustness as rob
from modelgen.models import get_model
from runtime.contract.loader import load_manifest
from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.io.campaign_file import parse_campaign
from runtime.io.config import load_config
from runtime.io.detector_config import parse_detectors
from runtime.studies.campaign import run_campaign
from runtime.studies.tolerance import OperatingPoint, drift_tolerance, peak_ratio

PAPER = (0.5, 0.5, 18.0)
FACTOR = 1.5                       # the bar: the report within 1.5x of campaigns


@pytest.fixture(scope="module")
def eha_bank():
    manifest = load_manifest("eha")
    cfg = load_config(manifest)
    det = parse_detectors((manifest.get("default_config") or {}).get("detectors"), manifest,
                          cfg.residuals, "declared")
    return Bank("eha", cfg), Truth("eha_truth"), det


@pytest.fixture(scope="module")
def c1g_tolerance(eha_bank):
    bank, truth, det = eha_bank
    return drift_tolerance(bank, truth, det, OperatingPoint(PAPER, 0.5, {}), "C1g", hint=0.0065)


def test_the_simulated_tolerance_brackets_where_a_flag_rises(eha_bank, c1g_tolerance):
    bank, truth, det = eha_bank
    t = c1g_tolerance
    point = OperatingPoint(PAPER, 0.5, {})
    assert t["at_nominal"] < 1.0 and 0.0005 < t["tolerance"] < 0.05, t
    lo, hi = t["within"]
    assert hi / lo <= 1.05 + 1e-12
    sign = t["sign"]
    # the bracket's ends, evaluated again: below it no flag reaches its threshold, above it one
    assert peak_ratio(bank, truth, det, point, "C1g", sign * lo)["ratio"] < 1.0
    up = peak_ratio(bank, truth, det, point, "C1g", sign * hi)
    assert up["ratio"] >= 1.0 and up["flag"] == t["flag"]
    assert set(t["per_sign"]) == {"+", "-"}
    assert t["tolerance"] == min(v["tolerance"] for v in t["per_sign"].values())


def test_a_campaign_agrees_with_the_simulated_tolerance(eha_bank, c1g_tolerance, tmp_path):
    """Other seeds, the campaign's planning and evaluation: the fault-free runs whose plant's
    C1g drifted by less than tolerance / 1.5 (of that sign) raise no false alarm, and those
    beyond 1.5 x tolerance all do."""
    per = {s: c1g_tolerance["per_sign"][s]["tolerance"] for s in "+-"}
    span = 3.0 * max(v for v in per.values() if math.isfinite(v))
    camp = parse_campaign({
        "name": "c1g-drift", "seed": 77, "duration_s": 0.5, "model": "eha",
        "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
        "plant": {"C1g": {"rel": [-span, span]}}, "fault_free": {"runs": 48}})
    run_campaign(camp, tmp_path / "c", workers=1, progress=False)
    recs = [json.loads(line) for line in (tmp_path / "c" / "runs.jsonl").read_text().splitlines()]
    below = above = 0
    for r in recs:
        d = r["plant"]["C1g"]["rel"]
        tol = per["+" if d > 0 else "-"]
        alarm = r["tests"]["threshold"]["false_alarm"]
        if abs(d) < tol / FACTOR:
            below += 1
            assert not alarm, (d, tol)
        elif abs(d) > FACTOR * tol:
            above += 1
            assert alarm, (d, tol)
    assert below >= 8 and above >= 8, (below, above)


def test_a_flag_switched_off_has_no_tolerance():
    """The first-order tolerance with the flag that limits C1g switched off: inf in that
    estimator for that parameter and every constant, every other entry unchanged and equal to
    (threshold - |b0|) / |S| from the report's own sensitivities -- so C1g is then limited by a
    flag that is on, further away."""
    spec = get_model("eha")
    truth = idf.truth_trajectory(spec, idf.PAPER_COMMAND, 0.5, idf.truth_spec(spec))
    k0, n = round(0.05 / spec.T), round(2 * math.pi / 18.0 / spec.T)
    base = idf.filter_tuning(spec)
    names = ["C1g", "A"]
    on = rob.robustness(spec, truth, base, k0, n, names)
    lim_e, lim_f = on["per_constant"]["C1g"]["estimator"], on["per_constant"]["C1g"]["fault"]
    lim_p = next(q.name for q in spec.parameters if q.fault == lim_f)
    off = dataclasses.replace(base, per_estimator={lim_p: {lim_e: math.inf}})
    cut = rob.robustness(spec, truth, off, k0, n, names)
    thr = base.threshold
    for e in ("E1", "E2", "E3"):
        b0 = cut["estimators"][e]["nominal_bias"]
        for c in names:
            for q in spec.parameters:
                S = cut["estimators"][e]["sensitivity"][c][q.fault]
                t = cut["estimators"][e]["tolerance"][c][q.fault]
                if (e, q.name) == (lim_e, lim_p):
                    assert t == math.inf
                    continue
                assert S == on["estimators"][e]["sensitivity"][c][q.fault]
                assert t == pytest.approx((thr[q.name] - abs(b0[q.fault])) / abs(S), rel=1e-12)
    w = cut["per_constant"]["C1g"]
    assert (w["estimator"], w["fault"]) != (lim_e, lim_f)
    assert w["tolerance"] > on["per_constant"]["C1g"]["tolerance"]
    assert cut["thresholds"][lim_e][lim_p] == math.inf
    assert sum(r["flag_off"] for r in cut["ranking"]) == len(names)


def test_the_simulated_tolerance_replaces_the_model_side_one():
    robust = {"per_constant": {"A": {"tolerance": 0.02, "first_order": 0.03},
                               "beq": {"tolerance": 0.5, "first_order": 0.5},
                               "m": {"tolerance": 0.1, "first_order": 0.1},
                               "wv": {"tolerance": 0.2, "first_order": 0.2}},
              "weakest": {"constant": "A"}}
    checked = {"A": {"tolerance": 0.025, "flag": "BM1", "sign": 1},
               "beq": {"tolerance": 0.04, "flag": "FS1", "sign": -1},
               "m": {"skipped": "no such constant in the truth"}}
    out, warnings = rob.with_simulated(robust, checked)
    assert list(out["per_constant"]) == ["A", "beq", "m", "wv"]
    assert out["weakest"]["constant"] == "A" and out["weakest"]["tolerance"] == 0.025
    assert out["per_constant"]["A"]["agrees"] and out["per_constant"]["A"]["model_side"] == 0.02
    assert out["per_constant"]["beq"]["ratio_model_to_simulated"] == pytest.approx(12.5)
    assert out["per_constant"]["beq"]["agrees"] is False
    assert "agrees" not in out["per_constant"]["m"]
    assert out["per_constant"]["m"]["tolerance"] == 0.1
    assert out["simulated"]["disagree"] == ["beq"] and out["simulated"]["checked"] == ["A", "beq"]
    assert len(warnings) == 1 and warnings[0].startswith("beq: the simulated tolerance is 4 %")
    assert robust["per_constant"]["beq"]["tolerance"] == 0.5          # the input is unchanged


def test_cli_refuses_a_bad_count(cli):
    proc = cli(["observability", "--model", "eha", "--simulate", "some"])
    assert proc.returncode == 2 and "--simulate" in proc.stderr and "'all'" in proc.stderr


def test_design_says_which_declared_drift_the_bank_tolerates(tmp_path):
    """``ehafdd design`` on a plant whose friction drifts by up to 10 %: design.json gives the
    designed file's simulated tolerance of beq, and the design's own validation (other runs)
    agrees with it (no false alarm below tolerance / 1.5, one in every run beyond 1.5x).  With
    no process fault to keep sensitive to, the design's thresholds absorb the drift; the paper's
    bank, checked the same way, does not tolerate it, and says so."""
    from runtime.studies.design import check_drift, design_bank
    camp = parse_campaign({
        "name": "beq-drift", "seed": 9, "duration_s": 0.5, "model": "eha",
        "target_false_alarms_per_hour": 1.0,
        "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
        "plant": {"beq": {"rel": [-0.1, 0.1]}}, "fault_free": {"runs": 40},
        "fault": [{"target": "lvdt", "mode": "zero", "runs": 2, "start_s": [0.2, 0.3]}]})
    res = design_bank(camp, tmp_path / "bank.toml", workers=1, progress=False)
    d = res["drift_tolerance"]["beq"]
    assert d["declared"] == 0.1 and not d["exceeds"] and d["tolerance"] > 0.1
    assert d["tolerance"] == min(v for v in d["per_sign"].values() if v is not None)
    recs = [json.loads(line) for line in
            (tmp_path / "bank-design" / "validation" / "runs.jsonl").read_text().splitlines()]
    below = 0
    for r in recs:
        x = r["plant"]["beq"]["rel"]
        if r["target"] is None and abs(x) < d["per_sign"]["+" if x > 0 else "-"] / FACTOR:
            below += 1
            assert not r["tests"]["threshold"]["false_alarm"], x
    assert below >= 20
    paper = check_drift(camp, "eha", dict(load_manifest("eha")["default_config"]), "declared")
    p = paper["beq"]
    assert p["exceeds"] and 0.002 < p["tolerance"] < 0.05 and p["flag"]


def test_a_drift_exceeds_only_past_the_tolerance_of_its_own_sign():
    """Hand-built tolerances: +20 % / -8 %; a range [-0.05, 0.15] never reaches either, a
    one-sided [0, 0.3] passes only the + one, [-0.1, 0] only the - one."""
    from runtime.io.campaign_file import Range
    from runtime.io.plant import PlantDraw
    from runtime.studies.design import declared_per_sign, drift_verdict
    t = {"tolerance": 0.08, "sign": -1, "flag": "BM1", "duration_s": 0.5, "within": [0.078, 0.082],
         "per_sign": {"+": {"tolerance": 0.2}, "-": {"tolerance": 0.08}}}
    cases = {(-0.05, 0.15): False, (0.0, 0.3): True, (-0.1, 0.0): True, (0.0, 0.19): False}
    for (lo, hi), exceeds in cases.items():
        d = declared_per_sign(PlantDraw("beq", Range(lo, hi), True))
        assert d == {"+": max(hi, 0.0), "-": max(-lo, 0.0)}
        v = drift_verdict(d, t)
        assert v["exceeds"] is exceeds, (lo, hi)
        assert v["declared"] == max(abs(lo), abs(hi)) and v["per_sign"] == {"+": 0.2, "-": 0.08}
    choice = declared_per_sign(PlantDraw("beq", Range(0, 0, choice=(-0.02, 0.05)), True))
    assert choice == {"+": 0.05, "-": 0.02}
    broken = drift_verdict({"+": 0.01, "-": 0.0}, {**t, "tolerance": 0.0, "per_sign": {}})
    assert broken["exceeds"] and broken["per_sign"] == {"+": 0.0, "-": 0.0}


def test_a_bank_that_breaks_is_named_as_breaking_not_as_a_flag():
    """Where an estimator diverges before any flag rises the check says so, and so do the
    report's warnings; two zero tolerances agree."""
    robust = {"per_constant": {"A": {"tolerance": 0.004, "first_order": 0.004,
                                     "estimator": "E1", "fault": "bulk_modulus"},
                               "m": {"tolerance": 0.0, "first_order": 0.0,
                                     "estimator": "E3", "fault": "flex_seal"}}}
    checked = {"A": {"tolerance": 0.002, "flag": None, "breaks": "an estimator diverges",
                     "sign": 1},
               "m": {"tolerance": 0.0, "flag": "FS1", "sign": None}}
    out, warnings = rob.with_simulated(robust, checked)
    assert out["per_constant"]["m"]["agrees"] and out["per_constant"]["m"]["ratio_model_to_simulated"] == 1.0
    text = " ".join(warnings)
    assert "None" not in text
    assert rob.weakest_warning({"weakest": {"constant": "A", **out["per_constant"]["A"]}}
                               ).startswith("a 0.2 % error of A an estimator diverges")
    from modelgen.report.observability import _robustness_section
    md = "\n".join(_robustness_section({"robustness": {**out, "ranking": []}}))
    assert "None" not in md and "an estimator diverges" in md


def test_runs_too_short_to_evaluate_are_not_tolerated_but_skipped(eha_bank):
    bank, truth, det = eha_bank
    t = drift_tolerance(bank, truth, det, OperatingPoint(PAPER, 0.02, {}), "C1g", hint=0.01)
    assert "skipped" in t and "warm-up" in t["skipped"] and "tolerance" not in t


def test_the_count_of_constants_to_check_counts_only_those_checked(eha_bank):
    from runtime.studies.tolerance import check_report
    bank, _, det = eha_bank
    robust = {"per_constant": {"valve_wn": {"tolerance": 0.01}, "C1g": {"tolerance": 0.0065},
                               "A": {"tolerance": 0.0065}}}
    out = check_report(bank, det, OperatingPoint(PAPER, 0.5, {}), robust, limit=1)
    assert "skipped" in out["valve_wn"] and "tolerance" in out["C1g"] and "A" not in out
