"""The test-stand plant: a plant that is not the model, calibrated on ONE fault-free recording.

Plant (examples/plant/test-stand-plant.toml): A -1.5 %, Vo +5 %, m -4 %, beq +20 %, C1g -5 %,
C2g -25 %, a second-order servo valve (100 Hz, damping 0.7) and Coulomb friction 600 N.  The
shipped (uncalibrated) bank misdiagnoses a fault-free run of it; calibrated on one fault-free
recording (seed 77 and a command 0.4 + 1.0 sin(15 t) deg for 1 s -- neither the studies' seeds
nor their 0.5 + 0.5 sin(18 t)), the five paper cases and three fault-free seeds are diagnosed
correctly.  The delays are compared with the nominal plant's under the shipped bank (``eha``).

Two models are calibrated on the same recording: ``eha_valve2`` (second-order valve: every
delay within 2x of the nominal plant's) and the shipped default ``eha`` (first-order valve lag, an
effective ``wv``: every delay within 2x but the flex seal's isolation, 2.2x).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from runtime.engine.bank import Bank
from runtime.io.recording import read_recording
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study
from runtime.io.tomlio import read_toml

from modelgen.analysis.calibration import Data, calibrate
from modelgen.report.calibration import write_outputs
from modelgen.models import get_model
from modelgen.variant import read_constants, variant_folder

REPO = Path(__file__).resolve().parents[2]
PAPER = ["fault-free", "lvdt-failure", "pressure-failure", "flex-seal-fault",
         "bulk-modulus-fault"]


def _plant() -> dict:
    return read_toml(REPO / "examples/plant/test-stand-plant.toml", ValueError)["plant"]


def _case(name: str, plant: dict | None, seed: int | None = None):
    data = read_toml(REPO / f"examples/paper/{name}.toml", ValueError)
    if plant:
        data["plant"] = plant
    if seed is not None:
        data["seed"], data["name"] = seed, f"{name}-seed{seed}"
    return parse_scenario(data, f"{name} (test)")


@pytest.fixture(scope="module")
def calibration_recording(tmp_path_factory):
    """One fault-free recording of the issue's plant: another seed and command than the studies."""
    out = tmp_path_factory.mktemp("cal-recording")
    cal = parse_scenario({"name": "calibration-run", "duration_s": 1.0, "seed": 77,
                          "command": {"offset_deg": 0.4, "amplitude_deg": 1.0,
                                      "omega_rad_s": 15.0}, "plant": _plant()}, "calibration")
    run_study(cal, out, figures=False, bank=Bank("eha"))
    return out / "recording.csv"


def _check_fitted_eha(f: dict, held: dict) -> float:
    # what the data identifies of the plant's differences (effective values absorb the valve)
    assert f["wv"]["value"] < 0.95 * f["wv"]["nominal"]     # the slower 2nd-order valve
    # flex seal: isolated in 17.9 ms against 8.1 ms on the nominal plant (2.2x, the one delay
    # outside the 2x: the first-order lag does not describe the valve's transient after
    # the stiffness step; see docs/calibration.md)
    return 2.5


def _check_fitted_eha_valve2(f: dict, held: dict) -> float:
    # the model has the plant's structure now: the constants come out at the plant's values,
    # the valve's two (nominal 1300 rad/s, 1.3) at 100 Hz = 628 rad/s and 0.7 -- identified by
    # the recording's start-up step (the 6 mA current step excites the valve and the 46 Hz mode)
    assert "valve_wn" not in held and "valve_zeta" not in held
    assert f["valve_wn"]["value"] == pytest.approx(2 * math.pi * 100.0, rel=0.05)
    assert f["valve_zeta"]["value"] == pytest.approx(0.7, rel=0.05)
    assert f["A"]["change_rel"] == pytest.approx(-0.015, abs=0.004)
    assert f["Vo"]["change_rel"] == pytest.approx(0.05, abs=0.02)
    assert f["C2g"]["change_rel"] == pytest.approx(-0.25, abs=0.04)
    return 2.0


CHECKS = {"eha": _check_fitted_eha, "eha_valve2": _check_fitted_eha_valve2}


@pytest.mark.slow
@pytest.mark.parametrize("model", sorted(CHECKS))
def test_calibrated_bank_diagnoses_a_plant_that_is_not_the_model(model, calibration_recording,
                                                                 tmp_path):
    plant = _plant()
    shipped = Bank("eha")
    # 1. the shipped bank on the fault-free plant: false alarms
    res = run_study(_case("fault-free", plant), tmp_path / "uncal", figures=False,
                    recording=False, bank=Bank(model))
    assert res["diagnosis"] != "none" and res["false_alarm"]

    # 2. calibrate the model on the one fault-free recording of that plant
    spec = get_model(model)
    names = [q.name for q in spec.inputs] + [m.name for m in spec.measurements]
    rec = read_recording(calibration_recording, names, spec.T)
    result = calibrate(spec, [Data("cal", rec.t, rec.data[:, :1], rec.data[:, 1:], "x")])
    assert not result.warnings, result.warnings
    out = write_outputs(result, tmp_path / "calib",
                        [{"path": "cal", "sha256": "x", "role": "fit", "duration_s": 1.0}],
                        figures=False)
    f = result.fitted
    assert f["m"]["change_rel"] == pytest.approx(-0.04, abs=0.01)
    assert f["beq"]["change_rel"] == pytest.approx(0.20, abs=0.03)
    assert f["C1g"]["change_rel"] == pytest.approx(-0.05, abs=0.015)
    assert f["Fc"]["value"] == pytest.approx(600, rel=0.1)
    flex_bound = CHECKS[model](f, result.held)

    # 3. the calibrated bank (generated into the cache with these constants)
    folder = variant_folder(model, out["constants"])
    assert "generated" not in folder.parts[-3:-1]
    bank = Bank(str(folder))
    ident = read_constants(out["constants"])
    for case in PAPER:
        nominal = run_study(_case(case, None), tmp_path / f"nom-{case}", figures=False,
                            recording=False, bank=shipped)
        got = run_study(_case(case, plant), tmp_path / f"cal-{case}", figures=False,
                        recording=False, bank=bank)
        assert got["constants_file"]["sha256"] == ident["sha256"]
        assert got["diagnosis"] == (nominal["expected"] or "none"), (case, got["timeline"])
        assert not got["false_alarm"], (case, got["timeline"])
        if case == "fault-free":
            continue
        assert got["detection_time_s"] <= 2 * nominal["detection_time_s"], case
        bound = flex_bound if case == "flex-seal-fault" else 2.0
        assert got["isolation_time_s"] <= bound * nominal["isolation_time_s"], case
    for seed in (102, 103, 104):
        got = run_study(_case("fault-free", plant, seed), tmp_path / f"ff{seed}", figures=False,
                        recording=False, bank=bank)
        assert got["diagnosis"] == "none" and not got["false_alarm"], (seed, got["timeline"])
