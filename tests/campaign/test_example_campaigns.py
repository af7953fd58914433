"""Every campaign shipped in examples/ loads and plans, and says what its comments claim."""

from __future__ import annotations

import pytest

from runtime.io.campaign_file import load_campaign, plan_runs

from cli_support import REPO

EXAMPLES = sorted((REPO / "examples").glob("campaign-*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_every_example_campaign_plans(path):
    camp = load_campaign(path)
    plan = plan_runs(camp)
    assert len(plan) == sum(g.runs for g in camp.groups) > 0


def test_the_hours_campaign_holds_enough_fault_free_hours_for_its_target():
    import math
    from runtime.contract.loader import load_manifest
    from runtime.io.config import load_config
    camp = load_campaign(REPO / "examples" / "campaign-hours.toml")
    plan = plan_runs(camp)
    assert {r["group"] for r in plan} == {"fault-free"}
    # the operating time counted is after each run's warm-up; none in it bounds the rate at
    # -ln(0.05) / T per hour (95 %), which must reach the file's own target
    warmup = load_config(load_manifest("eha")).residuals.warmup_s
    hours = len(plan) * (camp.duration_s - warmup) / 3600
    assert hours >= 3.0 and -math.log(0.05) / hours <= camp.target_false_alarms_per_hour
    # commands drawn over campaign-1000's ranges, each run its own
    cmds = {tuple(r["scenario"]["command"].values()) for r in plan}
    assert len(cmds) == len(plan)
