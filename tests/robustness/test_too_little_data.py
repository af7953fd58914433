"""No evidence is not "no fault": a recording, or a post-fault stretch, shorter than warm-up +
persistence + settling gives ``unknown`` with a reason naming how much data is needed (seconds
and samples) and a warning on the console; a file without samples is refused (exit 2)."""

from __future__ import annotations

import json

import pytest

from runtime.cli import main
from runtime.fdi.residuals import evidence

T = 1e-5
# the shipped tuning of eha: warm-up 0.03 s, persistence 0.005 s, settling 0.02 s
NEED_S, NEED_N = 0.055, 5501


def test_evidence_boundary():
    e = evidence(NEED_N, T, 0.0, 0.03, 0.005, 0.02)                  # spans exactly 0.055 s
    assert e["sufficient"] and e["reason"] is None and e["needed_samples"] == NEED_N
    e = evidence(NEED_N - 1, T, 0.0, 0.03, 0.005, 0.02)
    assert not e["sufficient"] and "0.05499 s (5500 samples)" in e["reason"]
    assert "= 0.055 s (5501 samples at T = 1e-05 s)" in e["reason"]
    # enough data in all, too little after the fault
    e = evidence(10001, T, 0.0, 0.03, 0.005, 0.02, fault_start=0.08)
    assert not e["sufficient"] and e["after_fault_s"] == pytest.approx(0.02)
    assert e["after_fault_samples"] == 2001 and "run at least 0.135 s" in e["reason"]
    assert evidence(20001, T, 0.0, 0.03, 0.005, 0.02, fault_start=0.08)["sufficient"]


def _result(out):
    return json.loads((out / "result.json").read_text())


def test_diagnose_one_row_is_unknown_not_none(tmp_path, capsys):
    rec = tmp_path / "one.csv"
    rec.write_text("t,i_c,x,pm\n0,0.001,0.002,1000000\n")
    assert main(["diagnose", str(rec), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    cap = capsys.readouterr()
    res = _result(tmp_path / "o")
    assert res["diagnosis"] == "unknown" and res["flag_diagnosis"] == "none"
    assert res["diagnosis_reason"].startswith("too little data: the data span 0 s (1 sample)")
    assert f"{NEED_S:g} s ({NEED_N} samples" in res["diagnosis_reason"]
    assert res["evidence"]["sufficient"] is False and res["evidence"]["recorded_samples"] == 1
    assert "warning: too little data" in cap.err and f"{NEED_N} samples" in cap.err
    assert "diagnosis unknown" in cap.out


@pytest.mark.parametrize("text, needle", [("", "empty; expected a header line"),
                                          ("t,i_c,x,pm\n", "no samples after the header")])
def test_no_rows_is_refused(tmp_path, capsys, text, needle):
    """A file without samples is not a recording of anything: malformed input, exit 2, nothing
    written (a one-row file is a recording, just too short: unknown, above)."""
    rec = tmp_path / "r.csv"
    rec.write_text(text)
    assert main(["diagnose", str(rec), "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err and not (tmp_path / "o").exists()


def _study(tmp_path, name, duration, start):
    sc = tmp_path / f"{name}.toml"
    sc.write_text(f'name = "{name}"\nduration_s = {duration}\nseed = 1\n[[fault]]\n'
                  f'target = "lvdt"\nmode = "zero"\nstart_s = {start}\n')
    assert main(["study", str(sc), "--out", str(tmp_path / name), "--no-figures",
                 "--no-recording"]) == 0
    return _result(tmp_path / name)


def test_fault_inside_the_warm_up_is_unknown(tmp_path, capsys):
    """The issue's case: 0.02 s, LVDT lost at 0.01 s (inside the 0.03 s warm-up)."""
    res = _study(tmp_path, "short", 0.02, 0.01)
    assert res["diagnosis"] == "unknown" and res["correct"] is False
    assert "the data span 0.02 s (2001 samples)" in res["diagnosis_reason"]
    assert "warning: too little data" in capsys.readouterr().err


def test_too_little_data_after_the_fault(tmp_path, capsys):
    """0.1 s of data, the LVDT lost at 0.08 s: 0.02 s after the fault cannot settle."""
    res = _study(tmp_path, "late", 0.1, 0.08)
    assert res["flag_diagnosis"] == "none" and res["diagnosis"] == "unknown"
    assert "the fault at 0.08 s is followed by 0.02 s (2001 samples)" in res["diagnosis_reason"]
    assert "run at least 0.135 s" in capsys.readouterr().err
    # with enough data after it the same fault is isolated and nothing is said
    res = _study(tmp_path, "enough", 0.1, 0.04)
    assert res["diagnosis"] == "lvdt" and res["evidence"]["sufficient"]
    assert "warning" not in capsys.readouterr().err
