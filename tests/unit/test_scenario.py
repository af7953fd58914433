"""Scenario files: the schema, the errors, and the shipped examples."""

import pytest

from runtime.errors import ScenarioError
from runtime.io.scenario import load_scenario, parse_scenario
from runtime.studies.paper import paper_cases

PAPER_CASES = paper_cases()          # examples/paper/, the paper's five cases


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
    (base(fault=[{"target": "valve", "mode": "zero", "start_s": 0.1}]), "fault[0].target", "expected one of the fault targets of model 'eha': lvdt, pressure, current, flex_seal, bulk_modulus"),
    (base(fault=[{"target": "flex_seal", "mode": "ramp", "start_s": 0.1, "scale": 2}]), "fault[0].end_s", "ramp needs"),
    (base(fault=[{"target": "flex_seal", "mode": "step", "start_s": 0.1}]), "fault[0]", "needs value"),
    (base(fault=[{"target": "pressure", "mode": "zero", "start_s": 0.1, "feedback": True}]), "fault[0].feedback", "fed-back sensor (lvdt)"),
    (base(duration_s=-1), "duration_s", "positive"),
    (base(duration_s=float("nan")), "duration_s", "finite"),
    (base(duration_s="1"), "duration_s", "expected a number"),
    (base(colour="red"), "s.toml: colour: unknown key", "expected one of"),
    (base(command={"offset": 1}), "command.offset: unknown key", "expected one of"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "start_s": 0.1},
                 {"target": "lvdt", "mode": "bias", "start_s": 0.2, "value": 1e-3}]), "fault[1].target", "one fault per target"),
])
def test_errors_name_field_and_fix(data, field, fix):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, "s.toml")
    assert field in str(err.value) and fix in str(err.value)


def test_paper_cases_are_the_papers(repo):
    """examples/paper/ holds the paper's scenario (its section 4): command 0.5 + 0.5 sin(18 t)
    deg, LVDT and pressure signals lost, Ksd 800 -> 1800 kgf*m/deg, beta 7000 -> 1000 kgf/cm^2."""
    from runtime.io.scenario import PAPER_COMMAND
    cases = {c["name"]: parse_scenario(c, "paper") for c in PAPER_CASES}
    assert list(cases) == ["fault-free", "lvdt-failure", "pressure-failure", "flex-seal-fault",
                           "bulk-modulus-fault"]
    assert all(sc.command == PAPER_COMMAND and sc.duration_s == 0.5 for sc in cases.values())
    assert PAPER_COMMAND.as_tuple() == (0.5, 0.5, 18.0)
    f = {name: sc.faults[0] for name, sc in cases.items() if sc.faults}
    assert (f["lvdt-failure"].target, f["lvdt-failure"].mode, f["lvdt-failure"].start_s) == ("lvdt", "zero", 0.15)
    assert (f["pressure-failure"].target, f["pressure-failure"].mode, f["pressure-failure"].start_s) == ("pressure", "zero", 0.3)
    assert f["flex-seal-fault"].scale * 800 == pytest.approx(1800)
    assert f["bulk-modulus-fault"].scale * 7000 == pytest.approx(1000)
    assert [f[n].kind for n in f] == ["sensor", "sensor", "process", "process"]
    for name, sc in cases.items():          # the files are what `ehafdd paper` runs
        assert load_scenario(repo / "examples" / "paper" / f"{name}.toml").faults == sc.faults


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
