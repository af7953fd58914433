"""``ehafdd design``: a bank configuration for a campaign's plants and drift, on ``eha`` and on a
model file of a user's own actuator (the EMA).

The references are independent of the design code: the fault-free draw's own records (every
flag left on sits above every fault-free peak of its column), the paper's D-matrix (which flag
isolation cannot do without, derived by hand), the campaign's own summary for the validation,
and the thresholds of the written file for the smallest isolable change.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli_support import REPO, run_cli
from runtime.contract.loader import load_manifest
from runtime.errors import ConfigError
from runtime.fdi.diagnosis import dmatrix_from_manifest, restrict
from runtime.io.campaign_file import load_campaign, parse_campaign
from runtime.io.config import load_config
from runtime.studies.design import (DESIGN_SEED_OFFSET, choose_flags, design_bank,
                                    smallest_fault_changes)

EHA_CAMPAIGN = {
    "name": "design-small", "seed": 5, "duration_s": 0.5, "model": "eha",
    "target_false_alarms_per_hour": 1.0,
    "command": {"offset_deg": [0.3, 0.7], "amplitude_deg": [0.3, 0.7],
                "omega_rad_s": [14.0, 22.0]},
    "fault_free": {"runs": 20},
    "fault": [{"target": "flex_seal", "mode": "step", "runs": 8, "start_s": [0.1, 0.3],
               "scale": [1.5, 2.5]},
              {"target": "bulk_modulus", "mode": "step", "runs": 8, "start_s": [0.1, 0.3],
               "scale": [0.1, 0.5]},
              {"target": "lvdt", "mode": "zero", "runs": 4, "start_s": [0.1, 0.3]}]}


@pytest.fixture(scope="module")
def eha_design(tmp_path_factory):
    out = tmp_path_factory.mktemp("design") / "bank.toml"
    camp = parse_campaign(EHA_CAMPAIGN, "design-small.toml")
    return camp, out, design_bank(camp, out, workers=2, progress=False)


def _draw_peaks(folder):
    """Per column, the largest fault-free peak of the threshold test in a campaign's records."""
    rows = [json.loads(ln)["peaks"]["threshold"]["pre"] for ln in open(folder / "runs.jsonl")]
    return np.nanmax(np.array([[np.nan if v is None else v for v in r] for r in rows],
                              dtype=float), axis=0)


def test_every_flag_left_on_sits_above_the_draws_fault_free_peaks(eha_design):
    camp, out, res = eha_design
    man = load_manifest("eha", verify=False)
    rc = load_config(man, out).residuals                 # the file loads (isolability checked)
    thr = rc.threshold_matrix(man.parameter_names, ["E1", "E2", "E3"]).reshape(-1)
    draw = out.parent / "bank-design" / "fault-free"
    summary = json.loads((draw / "summary.json").read_text())
    assert summary["seed"] == camp.seed + DESIGN_SEED_OFFSET
    assert summary["runs"]["total"] == 20 and summary["groups"]["fault_free"]["target"] is None
    assert res["fault_free_draw"]["runs"] == 20
    peaks = _draw_peaks(draw)
    flags = res["flags"]
    assert [f["column"] for f in flags] == ["FS1", "FS2", "FS3", "BM1", "BM2", "BM3"]
    for j, f in enumerate(flags):
        assert f["peak"] == pytest.approx(peaks[j], rel=1e-3)
        if f["on"]:
            assert thr[j] >= f["threshold"] > peaks[j]       # rounded up, never below
        else:
            assert thr[j] == math.inf
    # the rule, flag by flag: off exactly where the threshold could not see the smallest fault
    change = {"Ksd": 0.5, "beta": 0.5}                       # scale [1.5, 2.5] and [0.1, 0.5]
    for f in flags:
        blind = f["threshold"] >= change[f["parameter"]]
        assert f["on"] == (not blind or f["why"].startswith("kept for isolation")), f


def test_the_validation_is_the_campaigns_own_summary(eha_design):
    _, out, res = eha_design
    summary = json.loads((out.parent / "bank-design" / "validation" / "summary.json").read_text())
    st = summary["statistics"]["threshold"]
    v = res["validation"]
    assert v["false_alarms"] == st["false_alarms"]["false_alarms"] == 0
    for c in ("flex_seal", "bulk_modulus", "lvdt"):
        assert v["isolation"][c] == st["classes"][c]["isolation"]["p"]
    assert v["isolation"]["flex_seal"] == 1.0 and v["isolation"]["bulk_modulus"] == 1.0
    assert summary["bank_config"] == "bank.toml"


def test_smallest_isolable_change_is_the_largest_threshold_of_its_row(eha_design):
    _, out, res = eha_design
    man = load_manifest("eha", verify=False)
    rc = load_config(man, out).residuals
    m = rc.threshold_matrix(["Ksd", "beta"], ["E1", "E2", "E3"])
    dm = restrict(dmatrix_from_manifest(man), np.isfinite(m).reshape(-1))
    for fault, p in (("flex_seal", 0), ("bulk_modulus", 1)):
        row = dm.matrix[dm.faults.index(fault)].reshape(2, 3)[p].astype(bool)
        assert res["smallest_isolable_change"][fault] == pytest.approx(m[p][row].max(), rel=1e-3)


def test_a_flag_isolation_needs_stays_on_the_others_go_worst_first():
    """Every beta flag above the smallest bulk-modulus change: by the paper's D-matrix (bulk
    modulus BM 110, pressure BM 101, LVDT BM 110, flex seal BM 000) BM3 (worst) and BM2 can go,
    but not BM1 as well -- the bulk-modulus row would be empty."""
    man = load_manifest("eha", verify=False)
    rc = load_config(man, None).residuals
    designed = np.array([[0.1, 0.1, 0.1], [0.6, 0.7, 0.9]])
    active, why = choose_flags(man, rc, designed, {"Ksd": (0.5, "f"), "beta": (0.5, "b")})
    np.testing.assert_array_equal(active, [[1, 1, 1], [1, 0, 0]])
    assert why[1, 0].startswith("kept for isolation") and "bulk_modulus" in why[1, 0]
    assert why[1, 2].startswith("off:") and why[0, 0].startswith("kept: 0.1 is below")


def test_the_flags_chosen_with_quiet_estimators_make_a_valid_file():
    """With E2 quiet on Ksd, switching off FS3, BM1 and BM2 would leave the quiet D-matrix
    without a flex-seal/LVDT distinction: the choice keeps what the file needs, and the file
    the choice gives loads (the configuration checks the quiet rows and the flags left
    together, as the bank and the export apply them)."""
    from runtime.io.config import parse_config
    man = load_manifest("eha", verify=False)
    base = {"model": "eha", "residuals": {"quiet": {"Ksd": ["E2"]}}}
    rc = parse_config(base, man, "q").residuals
    designed = np.array([[0.1, 0.1, 0.9], [0.9, 0.9, 0.1]])
    active, why = choose_flags(man, rc, designed, {"Ksd": (0.5, "f"), "beta": (0.5, "b")})
    thr = {p: {e: (0.2 if active[i, k] else math.inf) for k, e in enumerate(["E1", "E2", "E3"])}
           for i, p in enumerate(["Ksd", "beta"])}
    parse_config(dict(base, residuals={"quiet": {"Ksd": ["E2"]}, "threshold": thr}), man, "q")
    assert not active.all() and any(w.startswith("kept for isolation") for w in why.values())


def test_a_configuration_whose_quiet_rows_and_flags_left_do_not_isolate_is_refused():
    from runtime.io.config import parse_config
    man = load_manifest("eha", verify=False)
    bad = {"model": "eha", "residuals": {"quiet": {"Ksd": ["E1"]}, "threshold": {
        "Ksd": {"E1": 0.2, "E2": math.inf, "E3": math.inf}, "beta": 0.35}}}
    with pytest.raises(ConfigError, match="residuals.threshold with residuals.quiet: .*flex_seal"):
        parse_config(bad, man, "bad.toml")


def test_smallest_fault_changes_read_the_groups():
    man = load_manifest("eha", verify=False)
    camp = parse_campaign(dict(EHA_CAMPAIGN, fault=[
        {"target": "flex_seal", "mode": "step", "runs": 1, "start_s": 0.1, "scale": [1.3, 2.0]},
        {"target": "flex_seal", "mode": "step", "runs": 1, "start_s": 0.1, "scale": 0.8},
        {"target": "bulk_modulus", "mode": "step", "runs": 1, "start_s": 0.1,
         "scale": [0.9, 1.1]},                              # straddles 1: no smallest change
        {"target": "pressure", "mode": "zero", "runs": 1, "start_s": 0.1}]), "c.toml")
    got = smallest_fault_changes(camp, man)
    assert set(got) == {"Ksd"}
    assert got["Ksd"][0] == pytest.approx(0.2)                # x 0.8 beats x 1.3
    chosen = parse_campaign(dict(EHA_CAMPAIGN, fault=[
        {"target": "bulk_modulus", "mode": "step", "runs": 1, "start_s": 0.1,
         "scale": {"choice": [0.5, 1.0, 2.0]}}]), "c.toml")    # a choice: its smallest move
    assert smallest_fault_changes(chosen, man)["beta"][0] == pytest.approx(0.5)


def test_design_on_a_model_file_of_a_users_actuator(tmp_path):
    """The EMA of docs/your-own-actuator.md: nothing in the design names the EHA."""
    model = str(REPO / "examples" / "models" / "ema.py")
    out = tmp_path / "ema-bank.toml"
    r = run_cli(["design", str(REPO / "examples" / "models" / "ema-campaign.toml"), "--model",
                 model, "--out", str(out), "--runs", "8", "--workers", "1"])
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "ema-bank-design" / "design.json").read_text())
    assert [f["column"] for f in res["flags"]] == ["WR1", "WR2", "WR3", "VF1", "VF2", "VF3"]
    assert set(res["smallest_isolable_change"]) == {"winding", "friction"}
    assert res["fault_changes"] == {"R": {"change": 0.5, "group": "winding-step"},
                                    "b": {"change": 1.0, "group": "friction-step"}}
    assert res["validation"]["false_alarms"] == 0
    assert "validation on ema-campaign: isolation encoder" in r.stdout
    from runtime.crossing import bank_ref
    rc = load_config(load_manifest(bank_ref(model), verify=False), out).residuals
    assert np.isfinite(rc.threshold_matrix(["R", "b"], ["E1", "E2", "E3"])).any()


def test_nothing_to_design_from_is_refused(tmp_path):
    camp = parse_campaign(dict(EHA_CAMPAIGN, duration_s=0.02, fault_free={"runs": 2}, fault=[]),
                          "short.toml")
    with pytest.raises(ConfigError, match="no threshold could be designed"):
        design_bank(camp, tmp_path / "b.toml", workers=1, progress=False)
    assert not (tmp_path / "b.toml").exists()


def test_a_fleet_to_calibrate_needs_the_calibration(tmp_path):
    camp = load_campaign(REPO / "examples" / "campaign-fleet.toml")
    with pytest.raises(ConfigError, match=r"^calibrate: .*\[calibration\]"):
        design_bank(camp, tmp_path / "b.toml", runs=2, workers=1, progress=False)


def test_a_folder_it_did_not_write_is_not_deleted(eha_design, tmp_path):
    camp, _, _ = eha_design
    (tmp_path / "w" / "validation").mkdir(parents=True)
    (tmp_path / "w" / "validation" / "mine.txt").write_text("a user's file")
    with pytest.raises(ConfigError, match="^work: .*not a validation this design wrote"):
        design_bank(camp, tmp_path / "b.toml", work=tmp_path / "w", runs=2, workers=1,
                    progress=False)
    assert (tmp_path / "w" / "validation" / "mine.txt").is_file()


def test_cli_errors_name_the_option(tmp_path):
    r = run_cli(["design", str(REPO / "examples" / "campaign-small.toml"), "--out",
                 str(tmp_path / "b.toml"), "--bank", str(tmp_path / "missing.toml")])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--bank: " in r.stderr and "missing.toml is not a file" in r.stderr
    r = run_cli(["design", str(REPO / "examples" / "campaign-small.toml"), "--out",
                 str(tmp_path)])
    assert r.returncode == 2 and "--out: " in r.stderr and "is a folder" in r.stderr


def test_a_rerun_for_another_rate_resumes_the_draw_and_replaces_the_validation(eha_design,
                                                                              tmp_path):
    import shutil
    camp, done, first = eha_design
    out = tmp_path / "bank.toml"                 # a copy: the fixture's files stay as they are
    shutil.copy(done, out)
    shutil.copytree(done.parent / "bank-design", tmp_path / "bank-design")
    again = design_bank(camp, out, workers=2, progress=False, false_alarms_per_hour=0.01)
    assert again["fault_free_draw"] == first["fault_free_draw"]          # the same draw
    draw = json.loads((tmp_path / "bank-design" / "fault-free" / "summary.json").read_text())
    assert draw["run_info"]["runs_resumed"] == 20 and draw["run_info"]["runs_run"] == 0
    val = json.loads((tmp_path / "bank-design" / "validation" / "summary.json").read_text())
    assert val["run_info"]["runs_run"] == camp.n_runs                    # run again, replaced
    assert again["target_false_alarms_per_hour"] == 0.01
    lower = {f["column"]: f["threshold"] for f in first["flags"]}
    for f in again["flags"]:                     # a lower rate: no threshold comes down
        assert f["threshold"] >= lower[f["column"]]
    assert again["validation"] is not None
    assert "for 0.01 false alarm(s) per hour" in out.read_text()


def test_a_class_the_validation_loses_is_named_with_what_it_read(tmp_path):
    from runtime.studies.design import weak_classes
    rows = ([{"expected": "pressure", "tests": {"threshold": {"diagnosis": "none"}}}] * 7
            + [{"expected": "pressure", "tests": {"threshold": {"diagnosis": "pressure"}}}] * 2
            + [{"expected": "pressure", "tests": {"threshold": {"diagnosis": "unknown"}}}]
            + [{"expected": "lvdt", "tests": {"threshold": {"diagnosis": "lvdt"}}}] * 5
            + [{"expected": "pressure", "error": "truth not finite"}])
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    stats = {"classes": {"pressure": {"isolation": {"p": 0.2}}, "lvdt": {"isolation": {"p": 1.0}},
                         "none": {"isolation": {"p": 0.5}}}}
    assert weak_classes(tmp_path, stats) == {
        "pressure": {"isolation": 0.2, "read": {"none": 7, "pressure": 2, "unknown": 1}}}
    assert weak_classes(tmp_path, {"classes": {"lvdt": {"isolation": {"p": 0.95}}}}) == {}


def test_a_flag_on_a_parameter_its_estimator_holds_fixed_goes_off():
    """eha_flow's E3 holds kq fixed (q 0 in its declared tuning): FG3 can only be noise around
    a frozen value, so it goes off first, whatever its threshold; with every estimator holding
    beta, isolation keeps one BM flag (the bulk-modulus row would be empty) and says why."""
    man = load_manifest("eha_flow", verify=False)
    cfg = load_config(man, None)
    idx = man.parameter_indices
    held = np.array([[cfg.q[e, idx[i]] == 0 for e in range(3)] for i in range(3)])
    assert held.tolist() == [[False] * 3, [False] * 3, [False, False, True]]
    designed = np.full((3, 3), 0.05)
    active, why = choose_flags(man, cfg.residuals, designed, {}, held)
    np.testing.assert_array_equal(active, [[1, 1, 1], [1, 1, 1], [1, 1, 0]])
    assert why[2, 2] == "off: E3 holds kq fixed (no random walk): its estimate cannot follow a change"
    all_held = np.array([[False] * 3, [True] * 3, [False] * 3])
    active, why = choose_flags(man, cfg.residuals, designed, {}, all_held)
    assert active[1].sum() >= 1 and any(why[1, e].startswith("kept for isolation: E")
                                        for e in range(3))


def test_the_draw_can_be_of_longer_runs_than_the_campaign(tmp_path):
    """``--draw-duration``: the thresholds come from runs of that length (their hours say so),
    the validation is the campaign's own runs."""
    camp = parse_campaign(dict(EHA_CAMPAIGN, fault_free={"runs": 4}), "design-small.toml")
    res = design_bank(camp, tmp_path / "bank.toml", runs=4, workers=1, progress=False,
                      draw_duration_s=2.0, validate=False)
    ff = res["fault_free_draw"]
    warm = load_config(load_manifest("eha", verify=False), None).residuals.warmup_s
    assert ff["duration_s"] == 2.0
    assert ff["hours"] == pytest.approx(4 * (2.0 - warm) / 3600, rel=1e-3)
    r = run_cli(["design", str(REPO / "examples" / "campaign-small.toml"), "--out",
                 str(tmp_path / "b2.toml"), "--draw-duration", "-1"])
    assert r.returncode == 2 and "--draw-duration" in r.stderr and "Traceback" not in r.stderr


def test_runs_on_a_unit_whose_calibration_was_refused_are_left_out(tmp_path):
    """A refused unit runs on the model's nominal constants, which a bank for calibrated units is
    not designed for: its runs' peaks do not set the thresholds."""
    from runtime.studies.design import _peaks, refused_units
    rows = [{"run": 0, "unit": 3, "peaks": {"threshold": {"pre": [0.9, 0.8]}}},
            {"run": 1, "unit": 1, "peaks": {"threshold": {"pre": [0.1, 0.2]}}},
            {"run": 2, "unit": 3, "peaks": {"threshold": {"pre": [0.7, None]}}},
            {"run": 3, "unit": 2, "error": "truth not finite"}]
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    summary = {"fleet": {"units": {"1": {"calibration": {"accepted": True}},
                                   "3": {"calibration": {"accepted": False}},
                                   "2": {"calibration": {"accepted": True}}}}}
    assert refused_units(summary) == ["3"]
    assert refused_units({}) == []
    assert _peaks(tmp_path) == [[0.9, 0.8], [0.1, 0.2], [0.7, None]]
    assert _peaks(tmp_path, refused_units(summary)) == [[0.1, 0.2]]
