"""Seeded fault studies against the nonlinear truth: one per paper fault, every fault mode, and
fault-free seeds.  Each asserts the diagnosis, the signature, the detection time and the accuracy
of the estimates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.io.scenario import parse_scenario
from runtime.studies.paper import paper_cases
from runtime.studies.study import fault_records, run_recording, run_study, simulate

PAPER_CASES = paper_cases()          # examples/paper/, the paper's five cases
PAPER_ROWS = {  # the paper's Table 2
    "lvdt": {"FS": [1, 1, 0], "BM": [1, 1, 0]},
    "pressure": {"FS": [1, 0, 1], "BM": [1, 0, 1]},
    "flex_seal": {"FS": [1, 1, 1], "BM": [0, 0, 0]},
    "bulk_modulus": {"FS": [0, 0, 0], "BM": [1, 1, 1]},
}
CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}


@pytest.fixture(scope="module")
def bank():
    return Bank("eha")


@pytest.fixture(scope="module")
def truth(bank):
    return Truth(bank.manifest["truth"])


def study(bank, tmp_path, data, **kw):
    return run_study(parse_scenario(data, data["name"]), tmp_path / data["name"], figures=False,
                     recording=kw.pop("recording", False), bank=bank, **kw)


@pytest.mark.parametrize("case", PAPER_CASES[1:], ids=lambda c: c["name"])
def test_paper_case(bank, tmp_path, case):
    res = study(bank, tmp_path, case)
    fault = case["fault"][0]["target"]
    assert res["diagnosis"] == fault
    assert res["signature"] == PAPER_ROWS[fault]
    assert res["exact_match"] == fault
    assert not res["false_alarm"]
    assert 0 < res["detection_time_s"] < 0.03
    assert res["isolation_time_s"] < 0.2
    if fault in ("flex_seal", "bulk_modulus"):
        for est in res["estimates"].values():       # all three within 5 % of the new value
            assert est[fault] / res["truth"][fault] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("seed", [1, 7, 11, 23, 42])
def test_fault_free_seeds_raise_no_alarm(bank, tmp_path, seed):
    res = study(bank, tmp_path, {"name": f"ff{seed}", "duration_s": 0.5, "seed": seed,
                                 "command": CMD})
    assert res["diagnosis"] == "none" and not res["false_alarm"]
    assert res["first_flag_at_s"] is None
    for est in res["estimates"].values():
        assert est["flex_seal"] / res["truth"]["flex_seal"] == pytest.approx(1, abs=0.05)
        assert est["bulk_modulus"] / res["truth"]["bulk_modulus"] == pytest.approx(1, abs=0.15)


def _recording(bank, truth, faults, seed=3, n=20000):
    sc = parse_scenario({"name": "m", "duration_s": n * 1e-5, "seed": seed, "command": CMD,
                         "fault": faults}, "m")
    sf, sched = fault_records(sc, truth, bank)
    c = truth.start(np.random.SeedSequence(seed))
    rec, tr = truth.run(c, n, (0.5, 0.5, 18.0), sf, sched)
    return rec, tr


@pytest.mark.parametrize("target, col, value", [("lvdt", 0, 1e-3), ("pressure", 1, 2e6)])
def test_sensor_fault_modes_act_on_the_recorded_channel(bank, truth, target, col, value):
    """Each mode, against the same seeded run without the fault (monitored channel only)."""
    start = 0.1
    k0 = int(round(start / 1e-5))
    clean, _ = _recording(bank, truth, [])
    zero, _ = _recording(bank, truth, [{"target": target, "mode": "zero", "start_s": start}])
    stuck, _ = _recording(bank, truth, [{"target": target, "mode": "stuck", "start_s": start}])
    bias, _ = _recording(bank, truth, [{"target": target, "mode": "bias", "start_s": start, "value": value}])
    gain, _ = _recording(bank, truth, [{"target": target, "mode": "gain", "start_s": start, "scale": 0.5}])
    drift, _ = _recording(bank, truth, [{"target": target, "mode": "drift", "start_s": start, "value": value}])
    noise, _ = _recording(bank, truth, [{"target": target, "mode": "noise", "start_s": start, "value": value}])
    t = np.arange(clean.shape[0]) * 1e-5
    for rec in (zero, stuck, bias, gain, drift, noise):      # nothing changes before the start
        np.testing.assert_array_equal(rec[:k0, col], clean[:k0, col])
    assert np.all(zero[k0:, col] == 0)
    assert np.all(stuck[k0:, col] == clean[k0 - 1, col])
    np.testing.assert_allclose(bias[k0:, col] - clean[k0:, col], value, rtol=1e-9)
    np.testing.assert_allclose(gain[k0:, col], 0.5 * clean[k0:, col], rtol=1e-12)
    np.testing.assert_allclose(drift[k0:, col] - clean[k0:, col], value * (t[k0:] - start),
                               rtol=1e-6, atol=1e-9 * value)
    extra = noise[k0:, col] - clean[k0:, col]
    assert np.std(extra) == pytest.approx(value, rel=0.05) and abs(np.mean(extra)) < 0.05 * value
    # the controller's feedback is untouched by default: the truth position is the same
    np.testing.assert_array_equal(zero[:, 1 - col if target == "lvdt" else 2],
                                  clean[:, 1 - col if target == "lvdt" else 2])


@pytest.mark.parametrize("target, mode, extra, start", [
    ("lvdt", "stuck", {}, 0.15), ("lvdt", "gain", {"scale": 0.5}, 0.15),
    ("lvdt", "drift", {"value": 0.02}, 0.15), ("pressure", "stuck", {}, 0.3),
    ("pressure", "bias", {"value": 2e6}, 0.3), ("pressure", "gain", {"scale": 0.5}, 0.3),
    ("pressure", "drift", {"value": 20e6}, 0.3), ("pressure", "noise", {"value": 1e6}, 0.3),
])
def test_sensor_modes_are_isolated(bank, tmp_path, target, mode, extra, start):
    res = study(bank, tmp_path, {"name": f"{target}-{mode}", "duration_s": 0.5, "seed": 5,
                                 "command": CMD, "fault": [{"target": target, "mode": mode,
                                                            "start_s": start, **extra}]})
    assert res["diagnosis"] == target and not res["false_alarm"]


@pytest.mark.parametrize("mode, extra", [("bias", {"value": 1e-3}), ("noise", {"value": 0.5e-3})])
def test_weak_lvdt_modes_are_never_read_as_process_faults(bank, tmp_path, mode, extra):
    """Known limit: a 1 mm LVDT bias or 0.5 mm of extra noise flags only part of the LVDT
    pattern within 0.35 s; the bank says lvdt or unknown, never a process fault."""
    res = study(bank, tmp_path, {"name": f"lvdt-{mode}", "duration_s": 0.5, "seed": 5,
                                 "command": CMD, "fault": [{"target": "lvdt", "mode": mode,
                                                            "start_s": 0.15, **extra}]})
    assert res["diagnosis"] in ("lvdt", "unknown") and res["detection_time_s"] is not None


def test_parameter_ramp(bank, tmp_path):
    res = study(bank, tmp_path, {"name": "ramp", "duration_s": 0.5, "seed": 8, "command": CMD,
                                 "fault": [{"target": "flex_seal", "mode": "ramp", "start_s": 0.1,
                                            "end_s": 0.25, "scale": 2.0}]})
    assert res["diagnosis"] == "flex_seal"
    assert res["truth"]["flex_seal"] == pytest.approx(2.0 * res["nominal"]["flex_seal"])
    for est in res["estimates"].values():
        assert est["flex_seal"] / res["truth"]["flex_seal"] == pytest.approx(1, abs=0.05)


def test_lvdt_fault_in_the_feedback_drives_the_actuator_to_its_stop(bank, truth, tmp_path):
    sc = parse_scenario({"name": "fb", "duration_s": 0.3, "seed": 4, "command": CMD,
                         "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.1,
                                    "feedback": True}]}, "fb")
    data = simulate(sc, bank, truth)
    x = data.truth[:, data.truth_names.index("x")]
    stroke = truth.constant("stroke")
    assert np.all(np.isfinite(data.truth))
    assert x.max() > 0.9 * stroke                          # ran to the stop ...
    assert x.max() < stroke + 2e-3                         # ... and the stop held it
    assert data.evaluation.first_flag_at is not None


def test_recording_replays_to_the_same_diagnosis(bank, tmp_path):
    case = PAPER_CASES[1]
    res = study(bank, tmp_path, case, recording=True)
    rep = run_recording(res["recording"], tmp_path / "replay", figures=False)
    assert rep["diagnosis"] == res["diagnosis"] and rep["signature"] == res["signature"]
    for e in res["estimates"]:
        for p, v in res["estimates"][e].items():
            assert rep["estimates"][e][p] == pytest.approx(v, rel=1e-12)
    saved = json.loads((tmp_path / case["name"] / "result.json").read_text())
    assert saved["diagnosis"] == "lvdt" and saved["recording"].endswith("recording.csv")


def test_recording_with_a_known_fault_start_reports_the_studys_delays(bank, tmp_path):
    """``diagnose --fault-start``: a recording has no scenario, so the delays need the time the
    fault began; given it, the replay reports the study's detection and isolation delays."""
    case = PAPER_CASES[3]                                 # flex-seal step at 0.15 s
    res = study(bank, tmp_path, case, recording=True)
    start = res["fault_start_s"]
    rep = run_recording(res["recording"], tmp_path / "replay", figures=False,
                        fault_start_s=start)
    assert rep["detection_time_s"] == pytest.approx(res["detection_time_s"], abs=1e-9)
    assert rep["isolation_time_s"] == pytest.approx(res["isolation_time_s"], abs=1e-9)
    assert rep["false_alarm"] is False and rep["diagnosis"] == "flex_seal"
    assert rep["diagnoses"][-1]["isolation_time_s"] == pytest.approx(
        res["diagnoses"][-1]["isolation_time_s"], abs=1e-9)
    # a start after the first flag: the flag is a false alarm against it
    late = run_recording(res["recording"], tmp_path / "late", figures=False,
                         fault_start_s=start + 0.1)
    assert late["false_alarm"] is True and late["detection_time_s"] is None
    without = run_recording(res["recording"], tmp_path / "plain", figures=False)
    assert without["detection_time_s"] is None and without["fault_start_s"] is None
    with pytest.raises(ValueError, match="fault_start_s: 9 s is outside the recording"):
        run_recording(res["recording"], tmp_path / "bad", figures=False, fault_start_s=9.0)
