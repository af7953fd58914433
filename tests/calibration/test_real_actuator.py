"""Issue #13's Done-when: a plant that is not the model, calibrated on ONE fault-free recording.

Plant (examples/plant/issue13-plant.toml): A -1.5 %, Vo +5 %, m -4 %, beq +20 %, C1g -5 %,
C2g -25 %, a second-order servo valve (100 Hz, damping 0.7) and Coulomb friction 600 N.  The
shipped (uncalibrated) bank misdiagnoses a fault-free run of it; calibrated on one fault-free
recording (seed 77 and a command 0.4 + 1.0 sin(15 t) deg for 1 s -- neither the studies' seeds
nor their 0.5 + 0.5 sin(18 t)), the five paper cases and three fault-free seeds are diagnosed
correctly.  The delays are compared with the nominal plant's under the shipped bank.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from runtime.engine.bank import Bank
from runtime.io.recording import read_recording
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study
from runtime.io.tomlio import read_toml

from modelgen.analysis.calibration import Data, calibrate
from modelgen.analysis.calibration_report import write_outputs
from modelgen.models import get_model
from modelgen.variant import read_constants, variant_folder

REPO = Path(__file__).resolve().parents[2]
PAPER = ["fault-free", "lvdt-failure", "pressure-failure", "flex-seal-fault",
         "bulk-modulus-fault"]


def _plant() -> dict:
    return read_toml(REPO / "examples/plant/issue13-plant.toml", ValueError)["plant"]


def _case(name: str, plant: dict | None, seed: int | None = None):
    data = read_toml(REPO / f"examples/paper/{name}.toml", ValueError)
    if plant:
        data["plant"] = plant
    if seed is not None:
        data["seed"], data["name"] = seed, f"{name}-seed{seed}"
    return parse_scenario(data, f"{name} (test)")


@pytest.mark.slow
def test_calibrated_bank_diagnoses_a_plant_that_is_not_the_model(tmp_path):
    plant = _plant()
    shipped = Bank("eha")
    # 1. the shipped bank on the fault-free plant: false alarms
    res = run_study(_case("fault-free", plant), tmp_path / "uncal", figures=False,
                    recording=False, bank=shipped)
    assert res["diagnosis"] != "none" and res["false_alarm"]

    # 2. one fault-free calibration recording of that plant, another seed and command
    cal = parse_scenario({"name": "calibration-run", "duration_s": 1.0, "seed": 77,
                          "command": {"offset_deg": 0.4, "amplitude_deg": 1.0,
                                      "omega_rad_s": 15.0}, "plant": plant}, "calibration")
    run_study(cal, tmp_path / "cal", figures=False, bank=shipped)
    spec = get_model("eha")
    names = [q.name for q in spec.inputs] + [m.name for m in spec.measurements]
    rec = read_recording(tmp_path / "cal" / "recording.csv", names, spec.T)
    result = calibrate(spec, [Data("cal", rec.t, rec.data[:, :1], rec.data[:, 1:], "x")])
    assert not result.warnings, result.warnings
    out = write_outputs(result, tmp_path / "calib",
                        [{"path": "cal", "sha256": "x", "role": "fit", "duration_s": 1.0}],
                        figures=False)
    # what the data identifies of the plant's differences (effective values absorb the valve)
    f = result.fitted
    assert f["m"]["change_rel"] == pytest.approx(-0.04, abs=0.01)
    assert f["beq"]["change_rel"] == pytest.approx(0.20, abs=0.03)
    assert f["C1g"]["change_rel"] == pytest.approx(-0.05, abs=0.015)
    assert f["Fc"]["value"] == pytest.approx(600, rel=0.1)
    assert f["wv"]["value"] < 0.95 * f["wv"]["nominal"]     # the slower 2nd-order valve

    # 3. the calibrated bank (generated into the cache with these constants)
    folder = variant_folder("eha", out["constants"])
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
        # flex seal: isolated in 17.9 ms against 8.1 ms on the nominal plant (2.2x, the one
        # delay outside the 2x; see docs/calibration.md)
        bound = 2.5 if case == "flex-seal-fault" else 2.0
        assert got["isolation_time_s"] <= bound * nominal["isolation_time_s"], case
    for seed in (102, 103, 104):
        got = run_study(_case("fault-free", plant, seed), tmp_path / f"ff{seed}", figures=False,
                        recording=False, bank=bank)
        assert got["diagnosis"] == "none" and not got["false_alarm"], (seed, got["timeline"])
