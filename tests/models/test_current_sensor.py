"""Current-sensor faults (the paper's future work) with ``eha_current``: the closed loop driven
by the command, i_c measured.  The bank is chosen from the reports; each of the five single
faults is isolated in seeded fault studies; the paper's model, with i_c as its input, reads a
current-sensor fault as a bulk-modulus change."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from modelgen.analysis import identifiability as idf
from modelgen.analysis import observability as ob
from modelgen.analysis.isolability import fault_signature_matrix, isolability
from modelgen.models import get_model
from modelgen.analysis.observability import _sliding_windows
from modelgen.spec import Estimator
from modelgen.derive.symbolic import measurement_subsets
from runtime.fdi.diagnosis import dmatrix_from_manifest
from runtime.studies.paper import run_paper

CHEAP = ob.ReportOptions(duration=0.15, window_start=0.02, window=0.1, short_window=0.02,
                         rank_step=0.002, n_linear_points=2, n_generic=6, ekf=False,
                         empirical=False, sweep_amplitudes=(), sweep_omegas=())
FIVE = {  # fault -> (scenario fault, D-matrix row)
    "lvdt": ({"target": "lvdt", "mode": "zero", "start_s": 0.15}, {"FS": [1, 1, 0], "BM": [1, 1, 0]}),
    "pressure": ({"target": "pressure", "mode": "zero", "start_s": 0.3}, {"FS": [1, 0, 1], "BM": [1, 0, 1]}),
    "current": ({"target": "current", "mode": "zero", "start_s": 0.3}, {"FS": [0, 1, 1], "BM": [0, 1, 1]}),
    "flex_seal": ({"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 1800 / 800},
                  {"FS": [1, 1, 1], "BM": [0, 0, 0]}),
    "bulk_modulus": ({"target": "bulk_modulus", "mode": "step", "start_s": 0.15,
                      "scale": 1000 / 7000}, {"FS": [0, 0, 0], "BM": [1, 1, 1]}),
}


TOLERANCE = {"flex_seal": 0.05, "bulk_modulus": 0.1}     # fault-free spread about 1 % / 3 %


@pytest.fixture(scope="module")
def spec():
    return get_model("eha_current")


def test_report_runs_and_every_single_fault_has_its_own_signature(spec, banks):
    report = ob.observability_report(spec, CHEAP)
    assert all(e["observable"] for e in report["estimators"].values())
    assert all(e["nonlinear_rank"] == spec.n_x == 7 for e in report["estimators"].values())
    assert report["isolable"] == {f: True for f in FIVE}
    assert report["not_isolable_pairs"] == []
    rows = [tuple(r) for r in report["signature_matrix"]["matrix"]]
    assert len(set(rows)) == len(rows) == 5
    # the runtime derives the same D-matrix from the generated manifest
    dm = dmatrix_from_manifest(banks("eha_current").manifest)
    assert list(dm.faults) == report["signature_matrix"]["faults"]
    assert dm.matrix.tolist() == report["signature_matrix"]["matrix"]
    for fault, (_, row) in FIVE.items():
        assert dm.signature_dict(dm.row(fault)) == row


def test_the_bank_is_the_pairs_of_sensors(spec):
    """Why E1 (x, Pm), E2 (x, i_c), E3 (Pm, i_c): on the filter's time scale (50 ms windows) a
    single sensor does not identify Ksd and beta (3 x CRLB above the residual threshold) while
    every pair does, and leaving one sensor out per estimator gives every sensor fault a clean
    estimator."""
    bank = tuple(Estimator("+".join(v), tuple(v)) for v in measurement_subsets(spec).values())
    cand = dataclasses.replace(spec, bank=bank)
    tr = idf.truth_trajectory(cand, idf.PAPER_COMMAND, 0.45)
    F, H = idf.linearisation(cand, idf.model_trajectory(cand, tr))
    ks, W = _sliding_windows(idf.chunk_gramians(F, H, 500), 10)
    noise = idf.noise_levels(cand)
    limit = {"flex_seal": 0.2 / 3, "bulk_modulus": 0.35 / 3}
    weak = {}
    for est in bank:
        crlb = [idf.parameter_rel_std(cand, idf.crlb_std(idf.estimator_gramian(cand, est, w, noise)))
                for w, k in zip(W, ks) if k >= 5000]
        median = {f: float(np.median([c[f] for c in crlb])) for f in limit}
        weak[est.name] = [f for f in limit if median[f] > limit[f]]
    assert all(weak[m] for m in ("x", "pm", "i_c")), weak             # single sensors: weak
    assert not any(weak[m] for m in ("x+pm", "x+i_c", "pm+i_c")), weak  # pairs: identifiable
    sig = fault_signature_matrix(spec)
    assert all(isolability(sig)["isolable"].values())
    assert [e.measurements for e in spec.bank] == [("x", "pm"), ("x", "i_c"), ("pm", "i_c")]


@pytest.mark.parametrize("fault", list(FIVE))
def test_each_of_the_five_faults_is_isolated(study, fault):
    spec_fault, row = FIVE[fault]
    res = study("eha_current", fault, [spec_fault], seed=3)
    assert res["diagnosis"] == fault and res["correct"]
    assert not res["false_alarm"]
    assert 0 < res["detection_time_s"] < 0.02
    assert res["isolation_time_s"] < 0.05
    flagged = [any(bits[e] for bits in res["signature"].values()) for e in range(3)]
    assert flagged == [any(bits[e] for bits in row.values()) for e in range(3)]
    if fault in ("flex_seal", "bulk_modulus"):
        assert res["signature"] == row
        for est in res["estimates"].values():                  # all three follow the new value
            assert est[fault] / res["truth"][fault] == pytest.approx(1.0, abs=0.05)
    else:                                                     # the clean estimator stays right
        clean = ["E1", "E2", "E3"][flagged.index(False)]
        for p, v in res["estimates"][clean].items():
            assert v / res["truth"][p] == pytest.approx(1.0, abs=TOLERANCE[p])


@pytest.mark.parametrize("seed", [1, 7, 11])
def test_fault_free_runs_raise_no_alarm(study, seed):
    res = study("eha_current", f"ff{seed}", [], seed=seed)
    assert res["diagnosis"] == "none" and res["first_flag_at_s"] is None
    for est in res["estimates"].values():
        for p, v in est.items():
            assert v / res["truth"][p] == pytest.approx(1, abs=TOLERANCE[p])


@pytest.mark.parametrize("mode, extra", [("stuck", {}), ("bias", {"value": 1e-3}),
                                         ("gain", {"scale": 0.8}), ("drift", {"value": 0.02})])
def test_current_sensor_modes(study, mode, extra):
    """Every current-sensor mode but extra noise is isolated by eha_current; the paper's model,
    which takes i_c as its input, reads the same biased or scaled current as a bulk-modulus
    fault -- the limitation that made the paper assume a healthy current sensor."""
    fault = [{"target": "current", "mode": mode, "start_s": 0.15, **extra}]
    res = study("eha_current", f"cur-{mode}", fault, seed=6)
    assert res["diagnosis"] == "current" and not res["false_alarm"]
    if mode in ("bias", "gain"):
        paper = study("eha", f"eha-cur-{mode}", fault, seed=6)
        assert paper["diagnosis"] == "bulk_modulus"


def test_paper_cases_with_the_current_failure(tmp_path, banks):
    table = run_paper(tmp_path, model="eha_current", figures=False, other_modes=False)
    assert table["all_match"] and table["derived_equals_paper"]
    assert [(r["scenario"], r["diagnosis"]) for r in table["rows"]] == [
        ("fault-free", "none"), ("lvdt-failure", "lvdt"), ("pressure-failure", "pressure"),
        ("flex-seal-fault", "flex_seal"), ("bulk-modulus-fault", "bulk_modulus"),
        ("current-failure", "current")]
    assert "| current | 011 | 011 |" in (tmp_path / "dmatrix.md").read_text()


def test_scenario_file_with_model_and_the_command_in_the_recording(cli, repo, tmp_path):
    """``study`` on a scenario that names the model; the recording carries the command x_d
    (the bank's input) and ``diagnose`` replays it to the same diagnosis."""
    r = cli(["study", str(repo / "examples/models/current-failure.toml"), "--out",
             str(tmp_path / "s"), "--no-figures"])
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "s" / "result.json").read_text())
    assert res["model"] == "eha_current" and res["diagnosis"] == "current"
    header = (tmp_path / "s" / "recording.csv").open().readline().strip()
    assert header == "t,x_d,x,pm,i_c"
    r = cli(["diagnose", str(tmp_path / "s" / "recording.csv"), "--model", "eha_current",
             "--out", str(tmp_path / "d"), "--no-figures"])
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "d" / "result.json").read_text())
    assert rep["diagnosis"] == "current" and rep["signature"] == res["signature"]
    # --model overrides the scenario's model (the paper's bank cannot see the current sensor)
    r = cli(["study", str(repo / "examples/models/current-failure.toml"), "--model", "eha",
             "--out", str(tmp_path / "e"), "--no-figures", "--no-recording"])
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "e" / "result.json").read_text())["model"] == "eha"
