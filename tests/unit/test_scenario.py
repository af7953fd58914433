"""Scenario files: the schema, the errors, and the shipped examples."""

import pytest

from runtime.errors import ScenarioError
from runtime.paper import PAPER_CASES
from runtime.scenario import load_scenario, parse_scenario


def base(**kw):
    d = {"name": "s", "duration_s": 0.5, "fault": []}
    d.update(kw)
    return d


@pytest.mark.parametrize("data, field, fix", [
    (base(fault=[{"target": "lvdt", "mode": "ofset", "start_s": 0.1}]), "fault[0].mode",
     "expected one of zero, stuck, bias, gain, drift, noise, dropout for target 'lvdt'; got 'ofset'"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "start_s": 0.9}]), "fault[0].start_s",
     "not before the end"),
    (base(fault=[{"target": "lvdt", "mode": "bias", "start_s": 0.1}]), "fault[0].value", "needs a value"),
    (base(fault=[{"target": "valve", "mode": "zero", "start_s": 0.1}]), "fault[0].target", "expected one of"),
    (base(fault=[{"target": "flex_seal", "mode": "ramp", "start_s": 0.1, "scale": 2}]), "fault[0].end_s", "ramp needs"),
    (base(fault=[{"target": "flex_seal", "mode": "step", "start_s": 0.1}]), "fault[0]", "needs value"),
    (base(fault=[{"target": "pressure", "mode": "zero", "start_s": 0.1, "feedback": True}]), "fault[0].feedback", "only an lvdt"),
    (base(duration_s=-1), "duration_s", "positive"),
    (base(duration_s=float("nan")), "duration_s", "finite"),
    (base(duration_s="1"), "duration_s", "expected a number"),
    (base(colour="red"), "unknown key 'colour'", "expected one of"),
    (base(command={"offset": 1}), "command", "unknown key 'offset'"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "start_s": 0.1},
                 {"target": "lvdt", "mode": "bias", "start_s": 0.2, "value": 1e-3}]), "fault[1].target", "one fault per target"),
])
def test_errors_name_field_and_fix(data, field, fix):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, "s.toml")
    assert field in str(err.value) and fix in str(err.value)


def test_examples_match_paper_cases(repo):
    for case in PAPER_CASES:
        sc = load_scenario(repo / "examples" / "paper" / f"{case['name']}.toml")
        ref = parse_scenario(case, "ref")
        assert (sc.name, sc.duration_s, sc.seed, sc.command, sc.faults) == \
            (ref.name, ref.duration_s, ref.seed, ref.command, ref.faults)


def test_bad_files(tmp_path):
    p = tmp_path / "empty.toml"
    p.write_text("")
    with pytest.raises(ScenarioError, match="empty"):
        load_scenario(p)
    p.write_text("duration_s = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")
