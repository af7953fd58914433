"""Missing data, filter health, numerical limits: the documented failure behaviour."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_recording, run_study

CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}


@pytest.fixture(scope="module")
def bank():
    return Bank("eha")


def study(bank, tmp_path, name, recording=False, **kw):
    d = {"name": name, "duration_s": 0.5, "seed": 3, "command": CMD, **kw}
    return run_study(parse_scenario(d, name), tmp_path / name, figures=False,
                     recording=recording, bank=bank)


def test_long_pressure_dropout_is_a_pressure_fault_not_a_process_fault(bank, tmp_path):
    res = study(bank, tmp_path, "drop", fault=[{"target": "pressure", "mode": "dropout",
                                                "start_s": 0.2, "end_s": 0.3}])
    assert res["diagnosis"] == "pressure" and "dropout" in res["diagnosis_reason"]
    assert res["flag_diagnosis"] == "none"              # the estimates were not disturbed
    ch = res["sensor_channels"]["pm"]
    assert ch["dropout"] and ch["longest_gap_s"] == pytest.approx(0.1, abs=2e-5)
    assert ch["gap_start_s"] == pytest.approx(0.2, abs=2e-5)
    assert res["filter_health"]["E1"]["missing_samples"]["pm"] == ch["missing_samples"]
    assert res["filter_health"]["E2"]["missing_samples"]["pm"] == 0   # E2 does not use pm
    for e in ("E1", "E2", "E3"):
        assert res["estimates"][e]["flex_seal"] / res["truth"]["flex_seal"] == pytest.approx(1, abs=0.05)


def test_short_dropout_is_skipped_and_counted(bank, tmp_path):
    res = study(bank, tmp_path, "blip", fault=[{"target": "pressure", "mode": "dropout",
                                                "start_s": 0.2, "end_s": 0.202}])
    assert res["diagnosis"] == "none" and not res["false_alarm"]
    assert res["filter_health"]["E3"]["missing_samples"]["pm"] == 200


def test_current_dropout_holds_the_input(bank, tmp_path):
    res = study(bank, tmp_path, "idrop", fault=[{"target": "current", "mode": "dropout",
                                                 "start_s": 0.2, "end_s": 0.25}])
    assert res["diagnosis"] == "current" and "dropout" in res["diagnosis_reason"]
    assert not any(h["diverged"] for h in res["filter_health"].values())


def test_scattered_nan_in_a_recording(bank, tmp_path):
    study(bank, tmp_path, "rec", recording=True)
    lines = (tmp_path / "rec" / "recording.csv").read_text().splitlines()
    rng = np.random.default_rng(0)
    hit = rng.choice(np.arange(1000, len(lines)), size=2000, replace=False)
    for i in hit:
        f = lines[i].split(",")
        f[rng.integers(2, 4)] = "nan" if i % 2 else ""
        lines[i] = ",".join(f)
    (tmp_path / "holes.csv").write_text("\n".join(lines) + "\n")
    rep = run_recording(tmp_path / "holes.csv", tmp_path / "holes", figures=False)
    assert rep["diagnosis"] == "none"
    total = sum(c["missing_samples"] for c in rep["sensor_channels"].values())
    assert total == 2000
    assert rep["filter_health"]["E1"]["missing_samples"]["x"] + \
        rep["filter_health"]["E1"]["missing_samples"]["pm"] == 2000


def test_nonfinite_state_marks_the_estimator_diverged(bank):
    n = 3000
    t = np.arange(n) * 1e-5
    u = (3e-3 * np.sin(18 * t))[:, None]
    y = np.column_stack([7e-3 * np.sin(18 * t), 1e6 * np.sin(18 * t)])
    y[1500, 0] = 1e300                                # an absurd LVDT sample reaches E1 and E2
    run = bank.run(u, y, keep_P=False)
    assert run.status[2] == 0 and run.status[0] != 0 and run.status[1] != 0
    assert 1500 <= run.diverged_k[0] <= 1502
    assert np.isnan(run.x[-1, 0]).all() and np.isfinite(run.x[-1, 2]).all()


def test_innovation_consistency_names_the_estimators_a_failed_sensor_feeds(bank, tmp_path):
    res = study(bank, tmp_path, "pz", fault=[{"target": "pressure", "mode": "zero",
                                              "start_s": 0.2}])
    inc = {e: v["inconsistent"] for e, v in res["innovations"].items()}
    assert inc["E1"] and not inc["E2"]       # (E3, with its inflated R, may absorb it)
    assert res["innovations"]["E1"]["since_s"] >= 0.2
    assert res["diagnosis"] == "pressure"    # reported, not used to invalidate flags


@pytest.mark.parametrize("name, kw, expected", [
    ("zero-excitation", {"command": {"offset_deg": 0.5, "amplitude_deg": 0.0, "omega_rad_s": 18.0}}, "none"),
    ("current-saturation", {"command": {"offset_deg": 0.5, "amplitude_deg": 3.0, "omega_rad_s": 18.0}}, "none"),
    ("end-stop", {"command": {"offset_deg": 0.5, "amplitude_deg": 6.0, "omega_rad_s": 18.0}}, "none"),
    ("ksd-x10", {"fault": [{"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 10.0}]}, "flex_seal"),
    ("beta-x0.05", {"fault": [{"target": "bulk_modulus", "mode": "step", "start_s": 0.15, "scale": 0.05}]}, "bulk_modulus"),
])
def test_numerical_limits(bank, tmp_path, name, kw, expected):
    res = study(bank, tmp_path, name, **kw)
    assert res["diagnosis"] == expected, res["signature_text"]
    assert not any(h["diverged"] for h in res["filter_health"].values())
    json.loads((tmp_path / name / "result.json").read_text())   # valid JSON, no NaN
    if name == "zero-excitation":
        # the start-up step excites the first ~0.2 s; after that the command is constant
        assert res["excitation"]["unexcited_fraction"] > 0.3


def test_sample_period_mismatch_is_refused(bank, tmp_path):
    lines = ["t,i_c,x,pm"] + [f"{k * 1.5e-5!r},0,0,0" for k in range(10)]   # not a multiple of T
    (tmp_path / "slow.csv").write_text("\n".join(lines) + "\n")
    from runtime.errors import RecordingError
    with pytest.raises(RecordingError, match="differs from the model's T"):
        run_recording(tmp_path / "slow.csv", tmp_path / "o", figures=False)
    assert not (tmp_path / "o").exists()


def test_model_and_truth_with_different_sample_periods_are_refused(bank):
    """A bank runs at the truth's period or an integer multiple of it (every R-th truth sample);
    a truth slower than its bank is refused, naming the fix."""
    from runtime.errors import ScenarioError
    from runtime.studies.study import simulate
    from runtime.engine.truth import Truth
    truth = Truth(bank.manifest["truth"])
    truth.T = 2e-5                              # as if only the truth had been regenerated
    sc = parse_scenario({"name": "t", "duration_s": 0.01}, "t")
    with pytest.raises(ScenarioError, match="integer multiple of the truth's period"):
        simulate(sc, bank, truth)
