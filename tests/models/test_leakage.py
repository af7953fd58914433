"""Internal leakage as a third process fault: what the identifiability analysis says, with the
numbers, and the fault studies that confirm it.

* Lumped model (``eha_leakage``, the paper's sensors): leakage and compressibility share the
  pressure equation, but the leakage flow is in phase with Pm and the compressibility flow with
  Pm', so x + Pm together separate them (correlation of the two estimates about 0.05 over a
  period; every 50 ms CRLB below its limit).  The paper's bank also needs them from x alone and
  from Pm alone, and at the paper's command (18 rad/s) those are far too weak -- the D-matrix
  cannot be extended.  Four times the command frequency (72 rad/s) makes them identifiable.
* Two-chamber model (``eha_chambers``, p1 and p2 measured): at the paper's command the bank
  isolates the leakage beside Ksd and beta.
"""

from __future__ import annotations

import numpy as np
import pytest

from modelgen.analysis import identifiability as idf
from modelgen.analysis import observability as ob
from modelgen.models import get_model
from modelgen.analysis.observability import _sliding_windows

LIMIT = {"flex_seal": 0.2 / 3, "bulk_modulus": 0.35 / 3, "leakage": 0.5 / 3}   # threshold / 3
PERIOD = 34907          # samples of one period of the paper's command
K0 = 5000               # the report's window start, 0.05 s


def analysis(name: str, omega: float) -> dict:
    """Per estimator: median 50 ms CRLB (relative), CRLB over a period, and the correlation of
    the beta and leakage estimates over a period (Fisher information of the bank's model)."""
    spec = get_model(name)
    tr = idf.truth_trajectory(spec, idf.Command(0.5, 0.5, omega), 0.45)
    F, H = idf.linearisation(spec, idf.model_trajectory(spec, tr))
    ks, W_short = _sliding_windows(idf.chunk_gramians(F, H, 500), 10)
    W = idf.window_gramians(F, H, K0, PERIOD)
    noise = idf.noise_levels(spec)
    n_s = len(spec.states)
    out = {}
    for est in spec.bank:
        short = [idf.parameter_rel_std(spec, idf.crlb_std(idf.estimator_gramian(spec, est, w,
                                                                                 noise)))
                 for w, k in zip(W_short, ks) if k >= K0]
        fim = idf.estimator_gramian(spec, est, W, noise)
        C = np.linalg.pinv(fim)
        b, leak = n_s + 1, n_s + 2
        out[est.name] = {
            "short": {f: float(np.median([s[f] for s in short])) for f in LIMIT},
            "period": idf.parameter_rel_std(spec, idf.crlb_std(fim)),
            "corr_beta_leak": float(C[b, leak] / np.sqrt(C[b, b] * C[leak, leak])),
        }
    return out


@pytest.fixture(scope="module")
def lumped():
    return analysis("eha_leakage", 18.0)


def weak(entry) -> list[str]:
    return [f for f in LIMIT if entry["short"][f] > LIMIT[f]]


def test_lumped_model_x_and_pm_together_separate_leakage_from_beta(lumped):
    e1 = lumped["E1"]
    assert weak(e1) == []
    assert e1["short"]["leakage"] < 0.02 and e1["short"]["bulk_modulus"] < 0.06
    assert e1["period"]["leakage"] < 1e-3 and e1["period"]["bulk_modulus"] < 2e-3
    assert abs(e1["corr_beta_leak"]) < 0.1          # quadrature: nearly uncorrelated


def test_lumped_model_single_sensors_cannot_at_the_papers_command(lumped):
    """x alone: 50 ms CRLB Ksd ~41 %, beta ~71 %, leakage ~24 %; Pm alone: beta ~111 %,
    leakage ~41 % -- against limits of 6.7, 11.7 and 16.7 %."""
    assert set(weak(lumped["E2"])) == {"flex_seal", "bulk_modulus", "leakage"}
    assert {"bulk_modulus", "leakage"} <= set(weak(lumped["E3"]))
    assert lumped["E2"]["short"]["leakage"] > 0.2 and lumped["E3"]["short"]["bulk_modulus"] > 1.0
    assert abs(lumped["E3"]["corr_beta_leak"]) > 0.5      # from Pm alone they trade off


def test_four_times_the_command_frequency_makes_the_lumped_bank_identify_all_three():
    fast = analysis("eha_leakage", 72.0)
    for name, entry in fast.items():
        assert weak(entry) == [], (name, entry["short"])
        assert max(entry["short"].values()) < 0.02


def test_two_chamber_model_identifies_leakage_at_the_papers_command():
    ch = analysis("eha_chambers", 18.0)
    assert weak(ch["E1"]) == [] and weak(ch["E2"]) == []          # (x, p1), (x, p2)
    assert weak(ch["E3"]) == ["leakage"]      # (p1, p2): only over longer windows ...
    assert ch["E3"]["period"]["leakage"] < 0.01                   # ... 0.4 % over a period


def test_reports_run_for_both_leakage_models():
    opts = ob.ReportOptions(duration=0.15, window_start=0.02, window=0.1, short_window=0.02,
                            rank_step=0.002, n_linear_points=2, n_generic=6, ekf=False,
                            empirical=False, sweep_amplitudes=(), sweep_omegas=())
    for name, sensors in (("eha_leakage", ["lvdt", "pressure"]),
                          ("eha_chambers", ["lvdt", "pressure_1", "pressure_2"])):
        rep = ob.observability_report(get_model(name), opts)
        assert all(e["observable"] for e in rep["estimators"].values()), name
        assert rep["signature_matrix"]["faults"] == sensors + ["flex_seal", "bulk_modulus",
                                                               "leakage"]
        assert all(rep["isolable"].values()), name           # structurally distinct rows
        assert rep["signature_matrix"]["flags"][-3:] == ["LK1", "LK2", "LK3"]


PROCESS = {
    "flex_seal": {"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 1800 / 800},
    "bulk_modulus": {"target": "bulk_modulus", "mode": "step", "start_s": 0.15, "scale": 1 / 7},
    "leakage": {"target": "leakage", "mode": "step", "start_s": 0.15, "scale": 2.5},
}


def _row(dm, fault):
    return dm.signature_dict(dm.row(fault))


def test_lumped_bank_at_the_papers_command_does_not_reproduce_the_dmatrix(study, banks):
    from runtime.fdi.diagnosis import dmatrix_from_manifest
    dm = dmatrix_from_manifest(banks("eha_leakage").manifest)
    exact = [study("eha_leakage", f, [PROCESS[f]], seed=4 + i)["signature"] == _row(dm, f)
             for i, f in enumerate(PROCESS)]
    assert not all(exact)           # single-sensor estimators raise flags of other parameters


@pytest.mark.parametrize("fault", list(PROCESS))
def test_lumped_bank_at_72_rad_s_isolates_every_process_fault(study, banks, fault):
    from runtime.fdi.diagnosis import dmatrix_from_manifest
    dm = dmatrix_from_manifest(banks("eha_leakage").manifest)
    res = study("eha_leakage", f"fast-{fault}", [PROCESS[fault]], seed=5, omega_rad_s=72.0)
    assert res["diagnosis"] == fault and res["signature"] == _row(dm, fault)
    for est in res["estimates"].values():
        assert est[fault] / res["truth"][fault] == pytest.approx(1, abs=0.05)


@pytest.mark.parametrize("fault, case", [
    ("none", []),
    ("lvdt", [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]),
    ("pressure_1", [{"target": "pressure_1", "mode": "zero", "start_s": 0.3}]),
    ("pressure_2", [{"target": "pressure_2", "mode": "zero", "start_s": 0.3}]),
    *[(f, [c]) for f, c in PROCESS.items()],
])
def test_two_chamber_bank_isolates_leakage_beside_ksd_and_beta(study, banks, fault, case):
    from runtime.fdi.diagnosis import dmatrix_from_manifest
    dm = dmatrix_from_manifest(banks("eha_chambers").manifest)
    res = study("eha_chambers", f"ch-{fault}", case, seed=7)
    assert res["diagnosis"] == fault and not res["false_alarm"]
    if fault in PROCESS:
        assert res["signature"] == _row(dm, fault)
        for est in res["estimates"].values():
            assert est[fault] / res["truth"][fault] == pytest.approx(1, abs=0.05)
    if fault == "none":
        for est in res["estimates"].values():
            assert est["leakage"] / res["truth"]["leakage"] == pytest.approx(1, abs=0.1)
