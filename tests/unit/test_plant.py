"""The ``[plant]`` table: validation against the truth manifest, the run-time vector, the record,
and a campaign's drawn plants.  Pure (manifests are read, nothing is compiled)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.contract.loader import load_manifest
from runtime.errors import ScenarioError
from runtime.io.campaign_file import parse_campaign, plan_runs
from runtime.io.plant import parse_plant, plant_record, plant_vector
from runtime.io.scenario import parse_scenario

TRUTH = load_manifest("eha_truth", verify=False)
NOMINAL = {c["name"]: c["value"] for c in TRUTH["constants"]}
INDEX = {**{c["name"]: i for i, c in enumerate(TRUTH["constants"])},
         **{e["name"]: e["index"] for e in TRUTH["effects"]}}


def scen(plant, model="eha"):
    return parse_scenario({"name": "s", "duration_s": 0.5, "model": model, "plant": plant}, "s.toml")


@pytest.mark.parametrize("plant, field, fix", [
    ({"Aa": {"rel": 0.01}}, "plant.Aa", "no constant or effect 'Aa'; constants: lT, m, A, Vo"),
    ({"Aa": 1.0}, "plant.Aa", "effects: valve_hz, valve_damping, coulomb_N, lvdt_bits"),
    ({"A": {"rel": -0.9}}, "plant.A.rel", "expected a relative change in (-0.9, 10)"),
    ({"A": {"rel": 10}}, "plant.A.rel", "got 10; give 0.02 for +2 %"),
    ({"A": {"rel": "1%"}}, "plant.A.rel", "expected a number"),
    ({"A": {"relative": 0.01}}, "plant.A", "written { rel = r }"),
    ({"A": 4.5}, "plant.A", "4.5 m^2 is 1000 x the nominal 0.0045 m^2"),
    ({"A": -4.5e-3}, "plant.A", "within 0.1 .. 11 x nominal"),
    ({"A": float("nan")}, "plant.A", "finite"),
    ({"A": True}, "plant.A", "expected a number"),
    ({"valve_hz": 0}, "plant.valve_hz", "expected a positive value in Hz, got 0"),
    ({"valve_hz": -90.0}, "plant.valve_hz", "got -90"),
    ({"valve_hz": 5000}, "plant.valve_hz", "above the 2000 Hz"),
    ({"valve_hz": 90, "valve_damping": 0}, "plant.valve_damping", "positive value"),
    ({"valve_damping": 0.8}, "plant.valve_damping", "needs valve_hz"),
    ({"valve_hz": {"rel": 0.1}}, "plant.valve_hz", "not a constant"),
    ({"coulomb_N": -1}, "plant.coulomb_N", "expected a value >= 0 in N, got -1"),
    ({"lvdt_bits": 12.5}, "plant.lvdt_bits", "integer number of bits in 4..32 (the sensor's ADC resolution), got 12.5"),
    ({"lvdt_bits": 3}, "plant.lvdt_bits", "got 3"),
    ({"pressure_bits": 33}, "plant.pressure_bits", "got 33"),
    ({"pressure_1_bits": 12}, "plant.pressure_1_bits", "no constant or effect"),  # eha_truth
    ("A", "plant", "expected a table"),
])
def test_errors_name_field_and_fix(plant, field, fix):
    with pytest.raises(ScenarioError) as err:
        scen(plant)
    msg = str(err.value)
    assert field in msg and fix in msg, msg
    assert "np.float64" not in msg


def test_names_come_from_the_scenarios_truth():
    """eha_chambers runs on eha_truth_leakage, whose chamber transducers have ranges: their
    <sensor>_bits exist there and not on eha_truth."""
    sc = scen({"pressure_1_bits": 12, "C_leak_nom": {"rel": 0.1}}, model="eha_chambers")
    leak = load_manifest("eha_truth_leakage", verify=False)
    p = plant_vector(sc.plant, leak)
    e = {x["name"]: x for x in leak["effects"]}
    assert p[e["pressure_1_bits"]["index"]] == 12
    c = [x["name"] for x in leak["constants"]]
    assert p[c.index("C_leak_nom")] == pytest.approx(1.1 * leak["constants"][c.index("C_leak_nom")]["value"])


def test_vector_values_and_defaults():
    sc = scen({"A": {"rel": 0.005}, "beq": 7.2e4, "valve_hz": 100, "coulomb_N": 600,
               "lvdt_bits": 16})
    p = plant_vector(sc.plant, TRUTH)
    assert len(p) == TRUTH["p_length"] == len(TRUTH["constants"]) + len(TRUTH["effects"])
    assert p[INDEX["A"]] == NOMINAL["A"] * 1.005
    assert p[INDEX["beq"]] == 7.2e4
    assert p[INDEX["valve_hz"]] == 100 and p[INDEX["valve_damping"]] == 0.7   # the default
    assert p[INDEX["coulomb_N"]] == 600 and p[INDEX["lvdt_bits"]] == 16
    assert p[INDEX["pressure_bits"]] == 0                                      # not quantised
    others = [i for n, i in INDEX.items() if n not in ("A", "beq", "valve_hz", "valve_damping",
                                                       "coulomb_N", "lvdt_bits")]
    nominal = plant_vector(parse_plant("plant", {}), TRUTH)
    assert np.array_equal(p[others], nominal[others])
    assert nominal[INDEX["valve_hz"]] == 0 and nominal[INDEX["coulomb_N"]] == 0


def test_record_lists_what_differs():
    rec = plant_record(scen({"C1g": {"rel": -0.05}, "valve_hz": 90}).plant, TRUTH)
    assert rec["nominal"] is False and list(rec["constants"]) == ["C1g"]
    assert rec["constants"]["C1g"]["rel"] == pytest.approx(-0.05)
    assert rec["constants"]["C1g"]["value"] == pytest.approx(0.95 * NOMINAL["C1g"])
    assert rec["effects"] == {"valve_hz": {"value": 90.0, "unit": "Hz", "default": False},
                              "valve_damping": {"value": 0.7, "unit": "1", "default": True}}
    assert plant_record(parse_plant("plant", None), TRUTH)["nominal"] is True


def test_campaign_draws_a_plant_per_run():
    camp = parse_campaign({"name": "c", "seed": 3, "duration_s": 0.5,
                           "fault_free": {"runs": 6},
                           "plant": {"A": {"rel": [-0.02, 0.02]}, "lvdt_bits": {"choice": [12, 16]},
                                     "valve_hz": [80, 120]}})
    plan = plan_runs(camp)
    plants = [r["scenario"]["plant"] for r in plan]
    rels = [pl["A"]["rel"] for pl in plants]
    assert all(-0.02 <= r <= 0.02 for r in rels) and len(set(rels)) == 6
    assert {pl["lvdt_bits"] for pl in plants} <= {12, 16}
    assert all(isinstance(pl["lvdt_bits"], int) for pl in plants)
    assert all(80 <= pl["valve_hz"] <= 120 for pl in plants)
    # the same campaign without [plant] draws the same commands (plant draws come last)
    plain = plan_runs(parse_campaign({"name": "c", "seed": 3, "duration_s": 0.5,
                                      "fault_free": {"runs": 6}}))
    assert [r["scenario"]["command"] for r in plain] == [r["scenario"]["command"] for r in plan]


def test_campaign_refuses_a_plant_it_would_draw_invalid():
    with pytest.raises(ScenarioError) as err:
        parse_campaign({"name": "c", "seed": 3, "duration_s": 0.5, "fault_free": {"runs": 2},
                        "plant": {"valve_hz": [-10, 10]}})
    assert "draws an invalid scenario" in str(err.value) and "plant.valve_hz" in str(err.value)


_NAMES = [c["name"] for c in TRUTH["constants"]] + [e["name"] for e in TRUTH["effects"]] + [
    "Aa", "valve", "x_bits", ""]
_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
    st.text(max_size=3), st.lists(st.floats(), max_size=2),
    st.dictionaries(st.sampled_from(["rel", "value", "min"]),
                    st.one_of(st.floats(allow_nan=True), st.integers(-50, 50), st.text(max_size=2)),
                    max_size=2))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(table=st.dictionaries(st.sampled_from(_NAMES), _VALUES, max_size=4))
def test_any_plant_table_is_accepted_or_refused_cleanly(table):
    """Whatever a [plant] table holds: a valid vector, or a ScenarioError naming plant.<key>."""
    try:
        sc = scen(table)
    except ScenarioError as exc:
        msg = str(exc)
        assert "s.toml: plant" in msg and "np.float64" not in msg, msg
        return
    p = plant_vector(sc.plant, TRUTH)
    assert p.shape == (TRUTH["p_length"],) and np.all(np.isfinite(p))
