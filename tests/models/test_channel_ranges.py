"""Declared plausible ranges of inputs and measurements (spec R1, the model side): validated in the
spec, written into the manifest, wide enough for every simulated case and tight enough for
garbage."""

from __future__ import annotations

import dataclasses
import json

import pytest

from modelgen.emit.codegen import emit
from modelgen.errors import ModelSpecError
from modelgen.models import get_model, load_model_file
from modelgen.params import SENSOR_RANGE

# every channel of the shipped eha family, by manifest name (SI)
EXPECTED = {"i_c": [-0.04, 0.04], "x": [-0.14, 0.14], "pm": [-42e6, 42e6],
            "x_d": [-0.14, 0.14], "p1": [-10.5e6, 31.5e6], "p2": [-10.5e6, 31.5e6]}
FAMILY = ["eha", "eha_linear", "eha_valve2", "eha_current", "eha_leakage", "eha_chambers",
          "eha_flow", "eha_flow_valve2", "eha_f32", "eha_current_f32"]


@pytest.mark.parametrize("model", FAMILY)
def test_committed_manifests_carry_every_channel_range(repo, model):
    m = json.loads((repo / "generated" / model / "manifest.json").read_text())
    channels = m["inputs"] + m["measurements"]
    assert channels
    for ch in channels:
        assert ch["range"] == pytest.approx(EXPECTED[ch["name"]], rel=1e-12), ch["name"]


def test_ranges_derive_from_the_model_constants():
    # twice the stroke (70 mm), the rated current (20 mA), the supply pressure (21 MPa)
    assert SENSOR_RANGE["x"] == pytest.approx((-0.140, 0.140))
    assert SENSOR_RANGE["i_c"] == pytest.approx((-0.040, 0.040))
    assert SENSOR_RANGE["pm"] == pytest.approx((-42e6, 42e6))
    assert SENSOR_RANGE["p_chamber"] == pytest.approx((-10.5e6, 31.5e6))
    # garbage is outside, the truth's saturated sensor spans inside
    assert not SENSOR_RANGE["i_c"][0] <= 1e30 <= SENSOR_RANGE["i_c"][1]
    for name, span in {"x": 0.070, "i_c": 0.025, "pm": 25e6}.items():
        lo, hi = SENSOR_RANGE[name]
        assert lo < -span and span < hi


def test_emitted_manifest_writes_the_declared_range():
    spec = get_model("eha")
    files = emit(spec)
    m = json.loads(files["eha/manifest.json"])
    assert [c["range"] for c in m["inputs"]] == [[-0.04, 0.04]]
    assert [c["range"] for c in m["measurements"]] == [[-0.14, 0.14], [-42e6, 42e6]]


def test_a_channel_without_range_is_written_as_null(repo):
    spec, = load_model_file(repo / "examples/models/my_eha.py")
    assert all(getattr(q, "range", None) is None for q in spec.inputs + spec.measurements)
    m = json.loads(emit(spec)[f"{spec.name}/manifest.json"])
    assert [c["range"] for c in m["inputs"] + m["measurements"]] == [None] * (
        len(spec.inputs) + len(spec.measurements))


@pytest.mark.parametrize("bad", [(1.0, 1.0), (2.0, -2.0), (0.0, float("inf")),
                                 (float("nan"), 1.0), (1.0,), "wide"])
def test_a_range_with_lo_not_below_hi_is_refused(bad):
    spec = get_model("eha")
    meas = (dataclasses.replace(spec.measurements[0], range=bad),) + spec.measurements[1:]
    with pytest.raises(ModelSpecError, match=r"eha\.measurements\.x\.range: expected"):
        dataclasses.replace(spec, measurements=meas)


def test_an_input_range_is_validated_too():
    spec = get_model("eha")
    with pytest.raises(ModelSpecError, match=r"eha\.inputs\.i_c\.range: expected finite lo < hi"):
        dataclasses.replace(spec, inputs=(dataclasses.replace(spec.inputs[0], range=(0.1, -0.1)),))
