"""Faults in sequence: a monitor reports them in order.  A flex-seal step at 0.15 s followed by a
lost pressure transducer at 0.3 s gives diagnoses [flex_seal, pressure] (the single-fault logic
saw flex_seal only), the reverse order [pressure, flex_seal]; ``diagnosis`` says what holds at
the end.  The rule (runtime.fdi.sequence) on flag histories built from the paper's Table 2, and
the D-matrix's overlap table in docs/failure-behaviour.md generated from the eha D-matrix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.contract.loader import load_manifest
from runtime.engine.bank import Bank
from runtime.fdi.diagnosis import dmatrix_from_manifest
from runtime.fdi.residuals import evaluate
from runtime.fdi.sequence import ambiguous, overlap_markdown, overlap_table, sequence
from runtime.io.scenario import parse_scenario
from runtime.io.tomlio import read_toml
from runtime.studies.study import run_study

REPO = Path(__file__).resolve().parents[2]
CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}
FLEX = {"target": "flex_seal", "mode": "step", "scale": 2.25}       # the paper's Fig. 7 step
PRESSURE = {"target": "pressure", "mode": "zero"}                   # the paper's Fig. 6 loss


@pytest.fixture(scope="module")
def dm():
    return dmatrix_from_manifest(load_manifest("eha", verify=False))


@pytest.fixture(scope="module")
def table2(dm):
    """The paper's Table 2 as printed (examples/paper/paper.toml), in D-matrix column order."""
    t2 = read_toml(REPO / "examples" / "paper" / "paper.toml", ValueError)["table2"]
    return {f: np.array(t2[f]["FS"] + t2[f]["BM"], dtype=bool) for f in t2}


def study(tmp_path, name, first, second):
    d = {"name": name, "duration_s": 0.5, "seed": 4, "command": CMD,
         "fault": [{**first, "start_s": 0.15}, {**second, "start_s": 0.3}]}
    return run_study(parse_scenario(d, name), tmp_path / name, figures=False, recording=False,
                     bank=Bank("eha"))


def test_flex_seal_then_pressure(tmp_path):
    res = study(tmp_path, "fs-then-pm", FLEX, PRESSURE)
    assert [d["fault"] for d in res["diagnoses"]] == ["flex_seal", "pressure"]
    fs, pm = res["diagnoses"]
    assert 0.15 < fs["start_s"] < 0.17 and 0.30 < pm["start_s"] < 0.32
    assert fs["isolated_on"] == "signature" and pm["isolated_on"] == ["flex_seal"]
    assert pm["isolation_time_s"] == pytest.approx(pm["start_s"] - 0.3)
    assert fs["cleared_at_s"] is None and pm["cleared_at_s"] is None
    assert res["diagnosis"] == "flex_seal+pressure" == res["expected"] and res["correct"]
    assert res["single_fault_diagnosis"] == "flex_seal"          # what the issue saw
    assert res["signature_text"] == "FS 111 / BM 101"
    cands = [e["candidate"] for e in res["timeline"]]
    assert "flex_seal" in cands and cands[-1] == "flex_seal+pressure"
    assert "in sequence" in res["diagnosis_reason"]


def test_pressure_then_flex_seal(tmp_path):
    res = study(tmp_path, "pm-then-fs", PRESSURE, FLEX)
    assert [d["fault"] for d in res["diagnoses"]] == ["pressure", "flex_seal"]
    pm, fs = res["diagnoses"]
    assert 0.15 < pm["start_s"] < 0.17 and 0.30 < fs["start_s"] < 0.35
    assert fs["isolated_on"] == ["pressure"]
    assert res["diagnosis"] == "pressure+flex_seal" and res["correct"]
    assert res["single_fault_diagnosis"] == "flex_seal"          # the pressure fault was hidden


def history(dm, pieces, n):
    """(n, n_cols) flags: each piece (row, start, end) sets the row's flags on [start, end)."""
    fl = np.zeros((n, len(dm.columns)), dtype=bool)
    for row, a, b in pieces:
        fl[a:b] |= row
    return fl


def test_sequence_on_table2_rows(dm, table2):
    t = np.arange(1000) / 1000
    # flex_seal from 100, pressure from 400 to 700: listed in order, pressure cleared at 700
    fl = history(dm, [(table2["flex_seal"], 100, 1000), (table2["pressure"], 400, 700)], 1000)
    s = sequence(dm, t, fl, 20)
    assert [(d["fault"], d["start_s"], d["settled_at_s"], d["cleared_at_s"])
            for d in s["diagnoses"]] == [("flex_seal", 0.1, 0.119, None),
                                         ("pressure", 0.4, 0.419, 0.7)]
    assert s["diagnosis"] == "flex_seal" and s["holding"] == ["flex_seal"]
    assert [c for _, c in s["timeline"]] == ["none", "flex_seal", "flex_seal+pressure",
                                             "flex_seal"]
    # a candidate that holds for less than the settling time is not established
    fl = history(dm, [(table2["flex_seal"], 100, 1000), (table2["pressure"], 400, 410)], 1000)
    assert [d["fault"] for d in sequence(dm, t, fl, 20)["diagnoses"]] == ["flex_seal"]
    # the bulk-modulus transient: an LVDT-like signature settles, then the pattern that holds
    fl = history(dm, [(table2["lvdt"], 100, 160), (table2["bulk_modulus"], 160, 1000)], 1000)
    s = sequence(dm, t, fl, 20)
    assert [(d["fault"], d["cleared_at_s"]) for d in s["diagnoses"]] == \
        [("lvdt", 0.16), ("bulk_modulus", None)]
    assert s["diagnosis"] == "bulk_modulus"


@pytest.mark.parametrize("first", ["lvdt", "pressure", "flex_seal", "bulk_modulus"])
@pytest.mark.parametrize("then", ["lvdt", "pressure", "flex_seal", "bulk_modulus"])
def test_every_second_fault_is_isolated_after_a_settled_first(dm, table2, first, then):
    """In the eha D-matrix every fault adds flags to every other one's row, and those flags
    name it uniquely: each ordered pair is reported in order (the overlap table says so) --
    except where the two rows together are also the rows of another pair (LVDT + pressure and
    flex seal + bulk modulus both raise every flag): there the second reads ``unknown`` and the
    first stays established, never a guess."""
    if first == then:
        return
    t = np.arange(600) * 1e-3
    fl = history(dm, [(table2[first], 100, 600), (table2[then], 300, 600)], 600)
    s = sequence(dm, t, fl, 20)
    if {first, then} in ({"lvdt", "pressure"}, {"flex_seal", "bulk_modulus"}):
        assert ambiguous(dm, (first, then)) is not None
        assert [d["fault"] for d in s["diagnoses"]] == [first]
        assert s["diagnosis"] == "unknown"
    else:
        assert ambiguous(dm, (first, then)) is None
        assert [d["fault"] for d in s["diagnoses"]] == [first, then]
        assert s["diagnosis"] == f"{first}+{then}"
    row = next(r for r in overlap_table(dm) if r["first"] == first and r["then"] == then)
    assert row["after"] == s["diagnosis"]


def test_two_sensor_faults_at_once_look_like_two_process_faults(dm, table2):
    """LVDT and pressure together raise every flag, as flex seal and bulk modulus together do:
    the single-fault logic says unknown, not a fault."""
    union = table2["lvdt"] | table2["pressure"]
    assert union.all() and (table2["flex_seal"] | table2["bulk_modulus"]).all()
    t = np.arange(300) * 1e-3
    s = sequence(dm, t, history(dm, [(union, 100, 300)], 300), 20)
    assert s["diagnosis"] == "unknown" and s["diagnoses"] == []


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 15), st.integers(1, 60)), min_size=1, max_size=12))
def test_single_fault_verdicts_unchanged(pieces):
    """Where the rule names no two faults at once, its final diagnosis is the single-fault
    logic's (runtime.fdi.residuals.evaluate), on random flag histories of row unions."""
    dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    rows = dm.matrix.astype(bool)
    blocks = []
    for mask, length in pieces:                   # each block: the union of a subset of rows
        sig = np.zeros(rows.shape[1], dtype=bool)
        for i in range(len(dm.faults)):
            if mask >> i & 1:
                sig |= rows[i]
        blocks.append(np.repeat(sig[None, :], length, axis=0))
    flags = np.vstack(blocks)
    n = len(flags)
    t = np.arange(n) * 1e-3
    est = np.ones((n, 3, 2))
    ev = evaluate(dm, t, est, np.ones(2), np.array([0.2, 0.35]), np.ones((n, 3), bool),
                  0.001, 0.001, 0.02, 1e-3, 0.0, flags=flags)
    seq = ev.sequence
    if all("+" not in c for _, c in seq["timeline"]):
        assert seq["diagnosis"] == ev.diagnosis


def test_overlap_table_in_the_docs_is_the_eha_dmatrix(dm):
    doc = (REPO / "docs" / "failure-behaviour.md").read_text()
    assert overlap_markdown(dm) in doc
