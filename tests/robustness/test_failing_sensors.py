"""Sensors that fail the way real ones do cannot silence the monitor (docs/failure-behaviour.md).

Each case is the paper's simulated recording (or a study) with one thing changed, diagnosed by
``run_recording`` (what ``ehafdd diagnose`` runs); the exported C package replays the same
classes of input in tests/export.  Every assertion here failed before the rules of
``runtime.fdi.health.sanitize`` (a bad value is a missing sample), the held flags of
``runtime.fdi.compiled.gate_flags``, the live-only isolation of
``runtime.fdi.diagnosis.isolate_live``, the ambiguity rule of ``runtime.fdi.sequence`` and the
verdict of ``runtime.studies.verdict.verdict``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_recording, simulate

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "examples" / "paper"
HOLD = {"offset_deg": 0.5, "amplitude_deg": 0.0, "omega_rad_s": 18.0}


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """name -> a recording CSV simulated by the runtime (the paper's cases and a few more)."""
    root = tmp_path_factory.mktemp("failing")
    bank = Bank("eha")
    truth = Truth(bank.manifest["truth"])
    cases = {n: tomllib.loads((PAPER / f"{n}.toml").read_text())
             for n in ("fault-free", "flex-seal-fault")}
    cases["hold-flex"] = {"duration_s": 0.5, "seed": 4, "command": HOLD,
                          "fault": [{"target": "flex_seal", "mode": "step", "start_s": 0.15,
                                     "scale": 2.25}]}
    cases["hold-free"] = {"duration_s": 0.5, "seed": 8, "command": HOLD}
    cases["hold-lvdt"] = {"duration_s": 0.8, "seed": 4, "command": HOLD,
                          "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.5}]}
    cases["hold-5s"] = {"duration_s": 5.0, "seed": 11, "command": HOLD}
    cases["hold-5s-plant"] = {"duration_s": 5.0, "seed": 13,
                              "command": dict(HOLD, offset_deg=0.8),
                              "plant": {"beq": {"rel": 0.1}, "Vo": {"rel": -0.05}}}
    cases["lvdt+pressure"] = {"duration_s": 0.5, "seed": 5, "fault": [
        {"target": "lvdt", "mode": "zero", "start_s": 0.15},
        {"target": "pressure", "mode": "zero", "start_s": 0.15}]}
    cases["lvdt+pressure-noise"] = {"duration_s": 0.5, "seed": 5, "fault": [
        {"target": "lvdt", "mode": "noise", "value": 5e-3, "start_s": 0.15},
        {"target": "pressure", "mode": "noise", "value": 5e6, "start_s": 0.15}]}
    cases["lvdt+pressure-bias"] = {"duration_s": 0.5, "seed": 5, "fault": [
        {"target": "lvdt", "mode": "bias", "value": 2e-3, "start_s": 0.15},
        {"target": "pressure", "mode": "bias", "value": 3e6, "start_s": 0.15}]}
    out = {}
    for name, d in cases.items():
        sc = parse_scenario(dict(d, name=name, model="eha"), name)
        out[name] = root / f"{name}.csv"
        simulate(sc, bank, truth, out[name])
    return out


def edited(src: Path, dst: Path, fn) -> Path:
    """``src`` with ``fn(i, fields)`` applied to every sample row (fields: t, i_c, x, pm)."""
    lines = src.read_text().splitlines()
    rows = [lines[0]]
    for i, ln in enumerate(lines[1:]):
        f = ln.split(",")
        fn(i, f)
        rows.append(",".join(f))
    dst.write_text("\n".join(rows) + "\n")
    return dst


def diagnose(path: Path, out: Path) -> dict:
    return run_recording(path, out, "eha", figures=False)


def test_one_infinite_input_sample_is_a_missing_sample(rec, tmp_path):
    """One +Inf coil-current sample at 10 ms: counted, held over, and the flex-seal fault is
    still isolated (the excitation sums and the bank never see it)."""
    p = edited(rec["flex-seal-fault"], tmp_path / "r.csv",
               lambda i, f: f.__setitem__(1, "inf") if i == 1000 else None)
    r = diagnose(p, tmp_path / "o")
    assert r["diagnosis"] == "flex_seal"
    assert r["sensor_channels"]["i_c"]["rejected_samples"] == 1
    assert r["sensor_channels"]["i_c"]["missing_samples"] == 1
    assert not any(h["diverged"] for h in r["filter_health"].values())


def test_an_absurd_input_sample_is_a_missing_sample(rec, tmp_path):
    """1e30 A is outside the current sensor's declared range: a missing sample, not a kick
    that kills two estimators."""
    p = edited(rec["flex-seal-fault"], tmp_path / "r.csv",
               lambda i, f: f.__setitem__(1, "1e30") if i == 1000 else None)
    r = diagnose(p, tmp_path / "o")
    assert r["diagnosis"] == "flex_seal"
    assert r["sensor_channels"]["i_c"]["rejected_samples"] == 1
    assert r["invalid_estimators"] == []


def test_a_railed_pressure_sensor_is_a_pressure_dropout(rec, tmp_path):
    p = edited(rec["fault-free"], tmp_path / "r.csv",
               lambda i, f: f.__setitem__(3, "inf") if i >= 20000 else None)
    r = diagnose(p, tmp_path / "o")
    assert r["diagnosis"] == "pressure"
    assert r["sensor_channels"]["pm"]["dropout"]
    assert r["sensor_channels"]["pm"]["rejected_samples"] == 30001


@pytest.mark.parametrize("edit", ["noise", "swapped"])
def test_garbage_on_the_channels_reads_unknown(rec, tmp_path, edit):
    """Pure noise on every channel, or x and pm swapped by the harness: no fault is named."""
    rng = np.random.default_rng(3)

    def noise(i, f):
        f[1], f[2], f[3] = (repr(float(v)) for v in rng.normal(0, [0.01, 0.01, 5e6]))

    def swap(i, f):
        f[2], f[3] = f[3], f[2]
    p = edited(rec["fault-free"], tmp_path / "r.csv", noise if edit == "noise" else swap)
    r = diagnose(p, tmp_path / "o")
    assert r["diagnosis"] == "unknown", r["diagnosis_reason"]
    if edit == "noise":            # every channel, the input's included, far above its sensor
        assert all(c["noisy"] for c in r["sensor_channels"].values())
        assert "read far noisier than their sensors" in r["diagnosis_reason"]
    else:                          # the LVDT channel holds pascals: out of range, a dropout ...
        assert r["sensor_channels"]["x"]["dropout"]
        assert r["sensor_channels"]["x"]["rejected_samples"] > 40000
        assert "which a lost lvdt does not raise" in r["diagnosis_reason"]   # ... contradicted


def test_lost_excitation_holds_a_settled_fault(rec, tmp_path):
    """A flex-seal step under a command that holds still: the fault settles while the step
    moves the actuator, and the verdict is held (marked) once nothing moves any more."""
    r = diagnose(rec["hold-flex"], tmp_path / "o")
    assert r["diagnosis"] == "flex_seal"
    assert r["excitation"]["held"] and r["excitation"]["held_since_s"] > 0.15
    assert "held" in r["diagnosis_reason"]
    # the fault-free twin is no fault, and held too
    r = diagnose(rec["hold-free"], tmp_path / "o2")
    assert r["diagnosis"] == "none" and r["excitation"]["held"]


def test_a_sensor_lost_while_the_plant_holds_still_is_found(rec, tmp_path):
    """The LVDT lost at 0.5 s, 0.14 s after the inputs stopped exciting the plant: the flags
    whose estimates the filters still know (std below a tenth of the threshold: E1's and E2's
    beta there) are reassessed, and they raise the LVDT's pattern.  With every flag held
    (informed_fraction = 0) the loss goes unseen (`none`, held)."""
    import dataclasses
    r = diagnose(rec["hold-lvdt"], tmp_path / "o")
    assert r["excitation"]["held_since_s"] < 0.5
    assert r["diagnosis"] == "lvdt" and r["signature_text"] == "FS 000 / BM 110"
    bank = Bank("eha")
    off = dataclasses.replace(bank.config, residuals=dataclasses.replace(
        bank.config.residuals, informed_fraction=0.0))
    r = run_recording(rec["hold-lvdt"], tmp_path / "o2", "eha", config=off, figures=False)
    assert r["diagnosis"] == "none" and r["excitation"]["held"]


@pytest.mark.parametrize("case", ["hold-5s", "hold-5s-plant"])
def test_long_holds_raise_no_alarm(rec, tmp_path, case):
    """5 s of holding still (4.6 s unexcited), on the model's plant and on one 10 % off in
    friction and 5 % in volume: the reassessed flags raise nothing (measured: an informed
    fraction of 0.15 instead of 0.1 raises FS 000 / BM 101 on both)."""
    r = diagnose(rec[case], tmp_path / "o")
    assert r["diagnosis"] == "none" and r["excitation"]["held"]
    assert r["signature_text"] == "FS 000 / BM 000"


def test_nothing_moving_is_not_evidence(rec, tmp_path):
    """Every channel 0: nothing excites the plant, so `none` would be a guess."""
    p = edited(rec["fault-free"], tmp_path / "r.csv",
               lambda i, f: f.__setitem__(slice(1, 4), ["0", "0", "0"]))
    r = diagnose(p, tmp_path / "o")
    assert r["diagnosis"] == "unknown"
    assert r["diagnosis_reason"].startswith("not excited")
    assert r["evidence"]["excited"] is False and r["evidence"]["excited_samples"] == 0


def test_two_sensors_lost_at_once(rec, tmp_path):
    """LVDT and pressure lost at the same instant raise every flag, as flex seal + bulk
    modulus would: the flags cannot say which; sensor health can -- both reading 0, or both
    turned to noise far above their sensors' (250x and 100x).  Both biased instead (no sensor
    health shows it), the answer is `unknown`, never a guess."""
    r = diagnose(rec["lvdt+pressure"], tmp_path / "o")
    assert r["diagnosis"] == "lvdt+pressure", r["diagnosis_reason"]
    assert r["sensor_channels"]["x"]["stuck"] and r["sensor_channels"]["pm"]["stuck"]
    assert r["sensor_channels"]["x"]["stuck_value"] == 0.0
    r = diagnose(rec["lvdt+pressure-noise"], tmp_path / "o2")
    assert r["diagnosis"] == "lvdt+pressure", r["diagnosis_reason"]
    assert r["sensor_channels"]["x"]["noisy"] and r["sensor_channels"]["pm"]["noisy"]
    assert not r["sensor_channels"]["i_c"]["noisy"] and not r["sensor_channels"]["x"]["stuck"]
    assert 200 < r["sensor_channels"]["x"]["noise_ratio"] < 300     # 5 mm on 20 um: 250
    r = diagnose(rec["lvdt+pressure-bias"], tmp_path / "o3")
    assert r["diagnosis"] == "unknown", r["diagnosis_reason"]
    assert r["signature_text"] == "FS 111 / BM 111"


def test_a_frozen_current_sensor_is_no_fault(rec, tmp_path):
    """The coil-current channel freezes (at 0, 0.02, 0.05, 0.1, 0.2 s) while the plant goes on
    following the command: the bank, driven by a constant current, raises flags, which mostly
    name a fault (bulk modulus: a false process fault before this rule).  The input has no
    D-matrix row, so the verdict is `unknown`, naming the frozen input (as a noisy input does)."""
    named = []
    for t0 in (0.0, 0.02, 0.05, 0.1, 0.2):
        held = {}

        def freeze(i, f, t0=t0, held=held):
            if float(f[0]) >= t0:
                f[1] = held.setdefault("i_c", f[1])
        p = edited(rec["fault-free"], tmp_path / f"r{t0}.csv", freeze)
        r = diagnose(p, tmp_path / f"o{t0}")
        assert r["sensor_channels"]["i_c"]["stuck"], t0
        assert abs(r["sensor_channels"]["i_c"]["stuck_since_s"] - t0) < 1e-4
        assert r["diagnosis"] == "unknown", (t0, r["diagnosis_reason"])
        assert "i_c at" in r["diagnosis_reason"] and "frozen input" in r["diagnosis_reason"]
        named += [r["flag_diagnosis"]] if r["flag_diagnosis"] not in ("none", "unknown") else []
    assert len(named) >= 3, named          # the flags alone would have named a fault


def test_noisy_channels_are_not_read_as_a_fault(rec, tmp_path):
    """The fault-free recording with only the pressure channel 200x noisier than its sensor
    from 0.2 s: its flags raise the pressure transducer's row and name it, and the noise
    confirms it; the fault-free channels are not noisy."""
    rng = np.random.default_rng(9)

    def noisy(i, f):
        if i >= 20000:
            f[3] = repr(float(f[3]) + float(rng.normal(0, 200 * 5e4)))
    r = diagnose(edited(rec["fault-free"], tmp_path / "r.csv", noisy), tmp_path / "o")
    assert r["diagnosis"] == "pressure", r["diagnosis_reason"]
    assert r["signature_text"] == "FS 101 / BM 101" and "flags name them" in r["diagnosis_reason"]
    assert r["sensor_channels"]["pm"]["noisy"]
    assert 150 < r["sensor_channels"]["pm"]["noise_ratio"] < 250
    r = diagnose(rec["fault-free"], tmp_path / "o2")
    assert not any(c["noisy"] for c in r["sensor_channels"].values())
    assert all(0.5 < c["noise_ratio"] < 2 for c in r["sensor_channels"].values())


BAD = st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e30,
                       -1e30, 5e-324])


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bursts=st.lists(st.tuples(st.integers(1, 3), st.integers(6000, 48000),
                                 st.integers(1, 200), BAD), min_size=1, max_size=4))
def test_short_bursts_of_bad_values_change_nothing(rec, tmp_path_factory, bursts):
    """A class, not a case: bursts (shorter than the dropout time) of NaN, +-Inf, +-1e308,
    +-1e30 or a denormal on any channel of the flex-seal recording leave the diagnosis
    `flex_seal` and every estimator healthy; each bad value is counted as a missing sample
    (a denormal is a valid, if odd, value)."""
    d = tmp_path_factory.mktemp("burst")
    bad = {}
    for ch, start, n, v in bursts:
        for i in range(start, start + n):
            bad[(i, ch)] = v
    p = edited(rec["flex-seal-fault"], d / "r.csv",
               lambda i, f: [f.__setitem__(c, repr(bad[(i, c)])) for c in (1, 2, 3)
                             if (i, c) in bad])
    r = diagnose(p, d / "o")
    assert r["diagnosis"] == "flex_seal", (bursts, r["diagnosis_reason"])
    assert r["invalid_estimators"] == []
    names = {1: "i_c", 2: "x", 3: "pm"}
    for c, name in names.items():
        n_bad = sum(1 for (i, cc), v in bad.items() if cc == c and v != 5e-324)
        assert r["sensor_channels"][name]["missing_samples"] == n_bad
