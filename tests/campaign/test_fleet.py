"""Fleet campaigns: units drawn once, runs spread over them with a drift on top, each unit
calibrated on its own fault-free recording before its runs (and reused on resume)."""

from __future__ import annotations

import json
import math
import os

import pytest

from runtime.errors import ScenarioError
from runtime.io.campaign_file import combine_drift, parse_campaign, plan_runs, unit_plant


def fleet(**over) -> dict:
    d = {"name": "fleet", "seed": 7, "duration_s": 0.2, "model": "eha",
         "fault_free": {"runs": 3},
         "fault": [{"target": "lvdt", "mode": "zero", "runs": 1, "start_s": 0.12}],
         "plant": {"units": 2, "A": {"rel": [-0.003, 0.003]}, "C1g": {"rel": [-0.03, 0.03]},
                   "coulomb_N": [200.0, 800.0], "drift": {"C1g": {"rel": [-0.02, 0.02]}}},
         "calibration": {"duration_s": 0.6,
                         "command": {"offset_deg": 0.4, "amplitude_deg": 0.6,
                                     "omega_rad_s": 15.0}}}
    d.update(over)
    return d


@pytest.mark.parametrize("plant, calibration, message", [
    ({"C1g": {"rel": 0.01}, "drift": {"C1g": {"rel": 0.01}}}, None, "plant.drift: a drift is"),
    ({"C1g": {"rel": 0.01}}, {"duration_s": 1.0}, "calibration: calibration is per unit"),
    ({"units": 2, "drift": {"C1g": 0.12}}, None, "plant.drift.C1g: a drift is relative"),
    ({"units": 0}, None, "plant.units: expected an integer >= 1"),
    ({"units": 2}, {"duration_s": 120.0}, "longer than the 60 s"),
    ({"units": 2}, {"colour": 1}, "calibration.colour: unknown key"),
])
def test_fleet_tables_are_validated(plant, calibration, message):
    d = fleet(plant=plant)
    if calibration is None:
        d.pop("calibration")
    else:
        d["calibration"] = calibration
    with pytest.raises(ScenarioError, match=message):
        parse_campaign(d, "f.toml")


def test_units_are_drawn_once_and_runs_carry_the_drift():
    camp = parse_campaign(fleet(), "f.toml")
    plan = plan_runs(camp)
    units = [unit_plant(camp, u) for u in range(camp.units)]
    assert units[0] != units[1]
    assert {s["unit"] for s in plan} <= {0, 1}
    for s in plan:
        unit, run = units[s["unit"]], s["scenario"]["plant"]
        assert run["coulomb_N"] == unit["coulomb_N"] and run["A"] == unit["A"]
        drift = (1 + run["C1g"]["rel"]) / (1 + unit["C1g"]["rel"]) - 1      # the run's own drift
        assert -0.02 <= drift <= 0.02
    # a unit's plant does not depend on the runs: more runs, same units
    more = parse_campaign(fleet(fault_free={"runs": 30}), "f.toml")
    assert [unit_plant(more, u) for u in range(2)] == units
    # the composition rule: relative on relative multiplies, on a value scales it
    assert combine_drift({"C1g": {"rel": 0.1}, "m": 900.0}, {"C1g": {"rel": 0.1},
                                                            "m": {"rel": -0.5},
                                                            "A": {"rel": 0.01}}) == \
        {"C1g": {"rel": pytest.approx(0.21)}, "m": 450.0, "A": {"rel": 0.01}}


def test_a_fleet_is_calibrated_per_unit_and_resumes(cli, tmp_path):
    path = tmp_path / "fleet.toml"
    import tomli_w
    path.write_text(tomli_w.dumps(fleet()))
    out = tmp_path / "out"
    r = cli(["campaign", str(path), "--out", str(out), "--workers", "1"])
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    camp = parse_campaign(fleet(), str(path))
    assert s["fleet"]["calibrated"] and set(s["fleet"]["units"]) == {"0", "1"}
    assert sum(u["runs"] for u in s["fleet"]["units"].values()) == 4
    for u in range(2):
        cal = json.loads((out / "units" / f"unit-{u:04d}" / "calibration.json").read_text())
        assert cal["accepted"], cal["warnings"]
        # the unit's flow gain, recovered by its calibration (A and C1g trade off a little)
        true = unit_plant(camp, u)["C1g"]["rel"]
        assert cal["fitted"]["C1g"]["change_rel"] == pytest.approx(true, abs=0.008)
        assert s["fleet"]["units"][str(u)]["plant"] == unit_plant(camp, u)
    assert (out / "fleet.png").is_file() and "## Fleet" in (out / "summary.md").read_text()
    cal0 = out / "units" / "unit-0000" / "constants.toml"
    mtime = os.stat(cal0).st_mtime_ns
    # resume: nothing is recalibrated or rerun, the summary is the same but for run_info
    r = cli(["campaign", str(path), "--out", str(out), "--workers", "2"])
    assert r.returncode == 0, r.stderr
    s2 = json.loads((out / "summary.json").read_text())
    assert os.stat(cal0).st_mtime_ns == mtime and s2["run_info"]["runs_run"] == 0
    s.pop("run_info"), s2.pop("run_info")
    assert s == s2
    # the same fleet on the nominal bank, beside it
    r = cli(["campaign", str(path), "--out", str(tmp_path / "nominal"), "--no-calibration"])
    assert r.returncode == 0, r.stderr
    n = json.loads((tmp_path / "nominal" / "summary.json").read_text())
    assert not n["fleet"]["calibrated"] and n["runs"]["total"] == 4


def test_bench_fleet_row_quick():
    """``ehafdd bench --fleet --quick``'s row: the shipped fleet file cut to 2 units, run through
    the command line; no timing is asserted (a benchmark, not a timed test)."""
    from runtime.bench.campaign import format_fleet, time_fleet
    row = time_fleet(quick=True)
    assert row["available"], row.get("reason")
    assert row["units"] == 2 and row["runs"] == 24 and row["calibrations_accepted"] <= 2
    assert row["wall_s"] > 0 and 0 <= row["correct_isolation"] <= 1
    assert "units" in format_fleet(row)[0]


def test_bench_hours_row_quick():
    """``ehafdd bench --hours --quick``'s row: the hours campaign cut to 22 runs of 5 s with the
    long-runs bank; its figures are the campaign's own (no timing asserted)."""
    from runtime.bench.campaign import add_hours_row, format_hours
    res = add_hours_row({"targets": []}, quick=True)
    row = res["hours"]
    assert row["available"], row.get("reason")
    assert row["runs"] == 22 and row["false_alarms"] == 0
    # 22 runs of 5 s after the 0.03 s warm-up; none in T hours bounds the rate at -ln(0.05) / T
    assert row["fault_free_hours"] == pytest.approx(22 * (5.0 - 0.03) / 3600, rel=1e-3)
    assert row["upper95_per_hour"] == pytest.approx(-math.log(0.05) / row["fault_free_hours"],
                                                    rel=1e-3)
    target = res["targets"][0]
    assert target["met"] is None and target["name"] == "hours_false_alarms_upper95_per_hour"
    assert "false alarm(s), 95 % bound" in format_hours(row)[0]


def test_a_fleet_of_a_model_file_is_calibrated_from_the_file(tmp_path):
    """``campaign --model PATH.py`` on a fleet with ``[calibration]``: the units are fitted with
    the model file (not the cache folder it is generated into), and their calibrated banks are
    variants of the file."""
    from cli_support import REPO, run_cli
    text = (REPO / "examples" / "campaign-fleet.toml").read_text()
    text = (text.replace("units = 20 ", "units = 2 ").replace("runs = 2200", "runs = 4")
            .replace("runs = 60", "runs = 1"))
    camp = tmp_path / "fleet.toml"
    camp.write_text(text)
    model = str(REPO / "examples" / "models" / "eha_friction.py")
    r = run_cli(["campaign", str(camp), "--model", model, "--out", str(tmp_path / "out"),
                 "--workers", "1"])
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["model_file"]["path"] == model
    units = s["fleet"]["units"]
    assert len(units) == 2 and all(u["calibration"] for u in units.values())


def test_the_fleet_summary_gives_the_calibrated_units_apart():
    """A unit whose calibration was refused runs on nominal constants: the summary gives the
    other units' isolation and false alarms apart (counted here by hand)."""
    from runtime.io.campaign_file import parse_campaign
    from runtime.studies.campaign_stats import fleet_summary
    camp = parse_campaign({"name": "f", "seed": 1, "duration_s": 0.5, "model": "eha",
                           "plant": {"units": 3, "C1g": {"rel": [-0.01, 0.01]}},
                           "fault_free": {"runs": 6}})

    def rec(run, unit, target, diagnosis, fa):
        t = {"diagnosis": diagnosis, "false_alarm": fa}
        return {"run": run, "unit": unit, "target": target, "expected": target or "none",
                "start_s": None if target is None else 0.2, "plant": {},
                "tests": {"threshold": t, "combined": t}}
    recs = [rec(0, 0, None, "none", False), rec(1, 1, None, "lvdt", True),
            rec(2, 1, None, "lvdt", True), rec(3, 2, None, "none", True),
            rec(4, 0, "lvdt", "lvdt", False), rec(5, 2, "lvdt", "unknown", False)]
    cal = {0: {"accepted": True}, 1: {"accepted": False}, 2: {"accepted": True}}
    f = fleet_summary(camp, recs, cal, 0.05)
    assert f["refused_units"] == ["1"]
    cu = f["calibrated_units"]
    assert (cu["units"], cu["runs"]) == (2, 4)
    assert cu["threshold"]["false_alarms"] == 1 and cu["threshold"]["faulty_runs"] == 2
    assert cu["threshold"]["correct_isolation"] == 0.5
    assert "calibrated_units" not in fleet_summary(camp, recs, {u: {"accepted": True}
                                                               for u in range(3)}, 0.05)
