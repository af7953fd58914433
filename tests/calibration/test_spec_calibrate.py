"""The spec's calibratable declarations, the manifest's record of them, and the variant's
refusals (modelgen side, fast)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from modelgen.errors import ModelSpecError
from modelgen.models import get_model
from modelgen.variant import constants_spec, variant_folder, with_constants

REPO = Path(__file__).resolve().parents[2]


def test_eha_declares_what_calibration_may_move():
    spec = get_model("eha")
    assert [c.name for c in spec.calibratable()] == ["m", "A", "Vo", "beq", "C1g", "C2g", "wv",
                                                     "Fc"]
    assert spec.constant("Fc").value == 0.0
    for c in spec.calibratable():
        lo, hi = c.calibrate
        assert lo <= c.value <= hi
    man = json.loads((REPO / "generated/eha/manifest.json").read_text())
    cal = {c["name"]: c["calibrate"] for c in man["constants"]}
    assert cal["Ksd_nom"] is None and cal["beta_nom"] is None and cal["lT"] is None
    assert cal["A"] == list(spec.constant("A").calibrate)


def test_spec_refuses_bad_calibrate_declarations():
    spec = get_model("eha")

    def swap(name, bounds):
        return tuple(dataclasses.replace(c, calibrate=bounds) if c.name == name else c
                     for c in spec.constants)
    with pytest.raises(ModelSpecError, match="constants.A.calibrate: expected finite lo"):
        dataclasses.replace(spec, constants=swap("A", (5e-3, 6e-3)))     # value outside
    with pytest.raises(ModelSpecError, match="nominal of an augmented parameter"):
        dataclasses.replace(spec, constants=swap("beta_nom", (1e8, 1e10)))


def test_with_constants_refuses_unknown_names_nominals_and_out_of_range():
    spec = get_model("eha")
    with pytest.raises(ModelSpecError, match="has no constant 'Aa'"):
        with_constants(spec, {"Aa": 1.0})
    with pytest.raises(ModelSpecError, match="outside the healthy range .* may already be faulty"):
        with_constants(spec, {"beta_nom": 2e8})          # a baseline 0.29 x the datasheet's
    with pytest.raises(ModelSpecError, match="outside the model's physical range"):
        with_constants(spec, {"A": 1.0})
    assert with_constants(spec, {"A": 4.6e-3}).constant("A").value == 4.6e-3


def test_variant_folder_is_in_the_cache_keyed_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("EHAFDD_CACHE_DIR", str(tmp_path / "cache"))
    f = tmp_path / "constants.toml"
    f.write_text('[calibration]\nmodel = "eha"\n[constants.A]\nvalue = 4.6e-3\n')
    a = variant_folder("eha", f)
    assert a.is_relative_to(tmp_path / "cache" / "variants") and a.name == "eha"
    man = json.loads((a / "manifest.json").read_text())
    assert {c["name"]: c["value"] for c in man["constants"]}["A"] == 4.6e-3
    assert man["constants_file"]["path"] == str(f.resolve())
    # the C sources are the shipped ones (constants are a run-time vector): shared library
    assert (a / "eha_casadi.c").read_text() == (REPO / "generated/eha/eha_casadi.c").read_text()
    assert variant_folder("eha", f) == a                       # reused
    f.write_text('[calibration]\nmodel = "eha"\n[constants.A]\nvalue = 4.7e-3\n')
    assert variant_folder("eha", f) != a                       # new content, new folder
    f.write_text('[calibration]\nmodel = "eha_current"\n[constants.A]\nvalue = 4.7e-3\n')
    with pytest.raises(ModelSpecError, match="was calibrated for model 'eha_current'"):
        constants_spec(get_model("eha"), f)
    f.write_text("[constants.A]\nvalue = 'big'\n")
    with pytest.raises(ModelSpecError, match="constants.A.value: expected a finite number"):
        variant_folder("eha", f)


def test_a_fit_that_stops_without_descent_restarts_from_the_nominal_constants(monkeypatch):
    """The second start: when the output-error fit from the equation-error start stops without
    descent (seen on fleet units with the second-order valve model), calibration fits again from
    the datasheet's constants and says so; the plant's constants are still recovered."""
    import dataclasses as dc

    import modelgen.analysis.calibration as cal
    from modelgen.analysis.calibration import procedure
    from runtime.bench.calibration import bench_recordings
    real, calls = procedure._fit, []

    def first_stalls(*args, **kw):
        sol = real(*args, **kw)
        calls.append(args[3].copy())            # the start point
        return dc.replace(sol, status="no descent") if len(calls) == 1 else sol
    monkeypatch.setattr(procedure, "_fit", first_stalls)   # the fits calibrate() starts
    t, u, y = bench_recordings(quick=True)[0]   # 0.5 s, A -1.5 %, ..., C1g -5 %, C2g -25 %
    res = cal.calibrate(get_model("eha"), [cal.Data("rec", t, u, y)])
    assert len(calls) >= 2
    assert not (calls[1] == calls[0]).all()     # the restart is from another point
    assert "restarted from the nominal constants" in res.method["equation_error"]
    assert res.method["status"] == "converged"
    assert res.fitted["C1g"]["change_rel"] == pytest.approx(-0.05, abs=0.01)
    assert res.fitted["beq"]["change_rel"] == pytest.approx(0.20, abs=0.03)
