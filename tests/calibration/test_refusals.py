"""What ``ehafdd calibrate`` refuses (exit 2, one line, never a traceback): a recording whose
channels are corrupted (swapped, sign-flipped, in other units, pure noise), one that holds
still (too weakly excited for the constants asked), and a unit already faulty (a constant at
the edge of its declared plausibility range)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study

from modelgen.analysis.calibration import CalibrationRefused, Data, calibrate
from modelgen.models import get_model

GOOD_PLANT = {"A": {"rel": 0.01}, "beq": {"rel": -0.1}}


def _record(tmp: Path, name: str, command, duration=0.5, plant=None, seed=7) -> Path:
    data = {"name": name, "duration_s": duration, "seed": seed,
            "command": dict(zip(("offset_deg", "amplitude_deg", "omega_rad_s"), command))}
    if plant:
        data["plant"] = plant
    run_study(parse_scenario(data, name), tmp / name, figures=False, bank=Bank("eha"))
    return tmp / name / "recording.csv"


def _load(path: Path):
    head = path.read_text().splitlines()[0].split(",")
    return head, np.loadtxt(path, delimiter=",", skiprows=1)


def _save(path: Path, head, a) -> Path:
    np.savetxt(path, a, delimiter=",", header=",".join(head), comments="", fmt="%.17g")
    return path


def _corrupt(kind: str, head, a):
    col = {n: i for i, n in enumerate(head)}
    b = a.copy()
    if kind == "swapped x and pm":
        b[:, [col["x"], col["pm"]]] = a[:, [col["pm"], col["x"]]]
    elif kind == "x sign-flipped":
        b[:, col["x"]] *= -1
    elif kind == "pm sign-flipped":
        b[:, col["pm"]] *= -1
    elif kind == "x in mm":
        b[:, col["x"]] *= 1000
    elif kind == "i_c in mA":
        b[:, col["i_c"]] *= 1000
    elif kind == "constant":
        b[:, 1:] = a[0, 1:]
    elif kind == "pure noise":
        rng = np.random.default_rng(1)
        for c, s in (("i_c", 2e-3), ("x", 1e-3), ("pm", 1e6)):
            b[:, col[c]] = rng.standard_normal(len(b)) * s
    return b


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("refusals")
    good = _record(tmp, "good", (0.3, 1.0, 25.0), plant=GOOD_PLANT)
    # holds still: a constant command of 2 deg with its start-up step cut off (the first 0.1 s)
    head, a = _load(_record(tmp, "hold", (2.0, 0.0, 1.0), duration=0.6))
    b = a[a[:, 0] >= 0.1 - 1e-9].copy()
    b[:, 0] -= b[0, 0]
    hold = _save(tmp / "hold-still.csv", head, b)
    # a unit whose oil's bulk modulus is half the datasheet's: Vo absorbs it (2 x)
    half = _record(tmp, "half-beta", (0.3, 1.0, 25.0), plant={"beta_nom": {"rel": -0.5}})
    return {"tmp": tmp, "good": good, "hold": hold, "half": half}


CORRUPTIONS = ["swapped x and pm", "x sign-flipped", "pm sign-flipped", "x in mm", "i_c in mA",
               "constant", "pure noise"]


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_a_corrupted_recording_is_refused_in_one_line(recs, kind, tmp_path, cli):
    head, a = _load(recs["good"])
    path = _save(tmp_path / "rec.csv", head, _corrupt(kind, head, a))
    p = cli(["calibrate", str(path), "--out", str(tmp_path / "o"), "--no-figures"])
    assert p.returncode == 2, (kind, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and "DLASCL" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ehafdd calibrate: error: "), p.stderr
    assert str(path) in lines[0] or kind == "constant"
    assert not (tmp_path / "o" / "constants.toml").exists()
    assert not (tmp_path / "o" / "constants.rejected.toml").exists()


def test_swapped_channels_name_the_breakdown_and_the_fix(recs, tmp_path):
    """Issue: x and pm exchanged ended in ``LinAlgError: SVD did not converge``."""
    spec = get_model("eha")
    head, a = _load(recs["good"])
    b = _corrupt("swapped x and pm", head, a)
    with pytest.raises(CalibrationRefused) as e:
        calibrate(spec, [Data("swapped.csv", b[:, 0], b[:, 1:2], b[:, 2:])])
    msg = str(e.value)
    assert msg.startswith("swapped.csv: the fit broke down (non-finite")
    assert "none swapped, sign-flipped or scaled" in msg and "x [m], pm [Pa]" in msg


def test_a_recording_that_holds_still_is_refused_naming_vo(recs, tmp_path, cli):
    """Issue: a recording without the start-up step was accepted (Vo held, the rest fitted on
    what the closed loop's noise excites).  Measured: Vo's std would be 5.45 % of its value
    (limit 5 %); its Fisher 95 % interval 27 % of its range (limit 20 %)."""
    p = cli(["calibrate", str(recs["hold"]), "--out", str(tmp_path / "o"), "--no-figures"])
    assert p.returncode == 2, p.stderr
    line = p.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert "the recording is too weakly excited to determine Vo (std" in line
    assert "Record a step or a sine that moves the actuator" in line
    assert "--fit (without Vo)" in line
    assert not (tmp_path / "o" / "constants.toml").exists()


def test_a_constant_the_recording_does_not_narrow_is_named_with_its_interval(recs):
    """The per-constant rule on the fit's Fisher information: with Vo given (--fit without
    it), the hold-still recording determines the rest (every Fisher 95 % interval <= 20 % of
    the range); with a stricter limit, the widest one is named with its numbers."""
    spec = get_model("eha")
    head, a = _load(recs["hold"])
    d = Data("hold.csv", a[:, 0], a[:, 1:2], a[:, 2:])
    res = calibrate(spec, [d], fit=["m", "A", "beq", "C1g", "C2g", "wv", "Fc"])
    frac = {n: 2 * 1.96 * f["std_gauss_newton"] / (f["bounds"][1] - f["bounds"][0])
            for n, f in res.fitted.items()}
    assert max(frac.values()) < 0.2 and max(frac, key=frac.get) == "m"
    from modelgen.analysis.calibration import Options
    with pytest.raises(CalibrationRefused, match=r"hold.csv: the recording is too weakly "
                       r"excited to determine m \(std [0-9.e+-]+ kg: 95 % interval [0-9.]+ % "
                       r"of its range \[468.7, 1875\] kg, limit 0.5 %\)"):
        calibrate(spec, [d], fit=["m", "A", "beq", "C1g", "C2g", "wv", "Fc"],
                  options=Options(max_interval_of_range=0.005))


def test_a_unit_with_half_the_bulk_modulus_is_refused(recs, tmp_path, cli):
    """Issue: Vo +100 % was accepted, and the healthy unit then read bulk_modulus."""
    p = cli(["calibrate", str(recs["half"]), "--out", str(tmp_path / "o"), "--no-figures"])
    assert p.returncode == 2, p.stderr
    line = p.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert ("the fit puts Vo = 0.001092 m^3 at the upper edge of its plausibility range "
            "[0.0005096, 0.001092] m^3: the unit may already be faulty, or a channel is "
            "mislabelled") in line
    assert not (tmp_path / "o" / "constants.toml").exists()


def test_the_good_recording_is_still_accepted_with_narrow_intervals(recs):
    """The same rules pass the fault-free recording: every Fisher 95 % interval is below 1 % of
    its range (measured 0.01-0.57 %) and every constant far from its bounds."""
    spec = get_model("eha")
    head, a = _load(recs["good"])
    res = calibrate(spec, [Data("good.csv", a[:, 0], a[:, 1:2], a[:, 2:])])
    assert not res.warnings and set(res.fitted) == {c.name for c in spec.calibratable()}
    for f in res.fitted.values():
        lo, hi = f["bounds"]
        assert 2 * 1.96 * f["std_gauss_newton"] / (hi - lo) < 0.01
    assert res.fitted["A"]["value"] == pytest.approx(4.5e-3 * 1.01, rel=3e-3)
    assert res.fitted["beq"]["value"] == pytest.approx(6e4 * 0.9, rel=0.02)
