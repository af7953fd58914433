"""The robustness report: sensitivity of the estimates to errors in the model's constants.

References: the model's exact symmetries (Ksd enters only as Ksd / lT^2, beta as beta / Vo), and the
nonlinear compiled bank run on the truth's data with a perturbed constant (central differences).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from modelgen.analysis import identifiability as idf
from modelgen.analysis import robustness as rob
from modelgen.errors import ModelSpecError
from modelgen.models import get_model, shipped_models

K0_S = 0.05


@pytest.fixture(scope="module")
def eha_report():
    spec = get_model("eha")
    truth = idf.truth_trajectory(spec, idf.PAPER_COMMAND, 0.5, idf.truth_spec(spec))
    k0 = round(K0_S / spec.T)
    n = round(2 * math.pi / 18.0 / spec.T)
    constants = rob.default_constants(spec) + ["lT"]     # lT is not calibrated: its symmetry is
    return spec, rob.robustness(spec, truth, idf.filter_tuning(spec), k0, n, constants,
                                nonlinear_check=1), (k0, n)


@pytest.fixture(scope="module")
def bank_data(needs_cc):
    """``bank_data(n) -> (bank, u, y)``: the compiled eha bank and n samples of the truth's
    noise-free closed loop under the paper's command."""
    from runtime.engine.bank import Bank
    from runtime.engine.truth import Truth
    bank, truth = Bank("eha"), Truth("eha_truth")
    cmd = (0.5, 0.5, 18.0)

    def get(n):
        rec, _ = truth.run(truth.start(np.random.SeedSequence(1)), n, cmd,
                           noise_std=np.zeros(len(truth.columns)), keep_truth=False)
        return (bank, truth.signals(bank.input_names, rec, 0, cmd),
                truth.signals(bank.measurement_names, rec, 0, cmd))
    return get


def test_exact_symmetries_are_recovered(eha_report):
    """Ksd / lT^2: an lT error of d is absorbed exactly by Ksd (1 + 2 d); beta / Vo: by beta (1 + d)
    (up to the chamber stiffening, which sees Vo alone)."""
    _, r, _ = eha_report
    for e, d in r["estimators"].items():
        assert d["sensitivity"]["lT"]["flex_seal"] == pytest.approx(2.0, abs=0.02), e
        assert abs(d["sensitivity"]["lT"]["bulk_modulus"]) < 0.03, e
        assert d["sensitivity"]["Vo"]["bulk_modulus"] == pytest.approx(1.0, abs=0.04), e
        assert abs(d["sensitivity"]["Vo"]["flex_seal"]) < 0.01, e


def test_largest_sensitivities_agree_with_the_compiled_bank(bank_data, eha_report):
    """The five largest entries against the nonlinear bank on the truth's noise-free data, with the
    model's constant changed by +-0.05 %: within 30 % (measured: within 15 %)."""
    spec, r, (k0, n) = eha_report
    bank, u, y = bank_data(k0 + n)
    names = [c["name"] for c in bank.manifest["constants"]]
    states = bank.manifest["states"]
    par = {s["fault"]: i for i, s in enumerate(states) if s["kind"] == "parameter"}
    top = sorted(r["ranking"], key=lambda x: -abs(x["sensitivity"]))[:5]
    d = 5e-4
    cache = {}
    for x in top:
        c = x["constant"]
        if c not in cache:
            runs = []
            for sign in (1, -1):
                p = bank.constants(**{c: bank.p[names.index(c)] * (1 + sign * d)})
                run = bank.run(u, y, p=p, decimate=10, keep_P=False)
                sel = run.k >= k0
                runs.append(run.x[sel].mean(axis=0))
            cache[c] = (runs[0] - runs[1]) / (2 * d)
        e = bank.names.index(x["estimator"])
        i = par[x["fault"]]
        simulated = cache[c][e, i] / states[i]["nominal"]
        assert simulated == pytest.approx(x["sensitivity"], rel=0.3), (x, simulated)


def test_tolerance_is_where_the_estimate_reaches_its_threshold(bank_data, eha_report):
    """The weakest constant's tolerance (checked with the nonlinear CasADi filters), against the
    compiled bank: at 0.7x it every estimate stays inside its threshold, at 1.4x one leaves it
    (window means, noise-free truth data, both signs of the error)."""
    spec, r, (k0, n) = eha_report
    w = r["weakest"]
    assert w["tolerance"] == min(v["tolerance"] for v in r["per_constant"].values())
    assert w["nonlinear"]["tolerance"] == w["tolerance"] <= w["first_order"]
    bank, u, y = bank_data(k0 + n)
    names = [c["name"] for c in bank.manifest["constants"]]
    states = bank.manifest["states"]
    par = [i for i, s in enumerate(states) if s["kind"] == "parameter"]
    thr = np.array([bank.config.residuals.threshold[states[i]["name"]] for i in par])
    nom = np.array([states[i]["nominal"] for i in par])

    def worst(rel):
        out = 0.0
        for sign in (1, -1):
            p = bank.constants(**{w["constant"]: bank.p[names.index(w["constant"])]
                                  * (1 + sign * rel)})
            run = bank.run(u, y, p=p, decimate=10, keep_P=False)
            dev = np.abs(run.x[run.k >= k0][:, :, par].mean(axis=0) / nom - 1) / thr
            out = max(out, float(dev.max()))
        return out
    assert worst(0.7 * w["tolerance"]) < 1.0 < worst(1.4 * w["tolerance"]), w


@pytest.mark.parametrize("model", sorted(shipped_models()))
def test_report_exists_for_every_shipped_model(model):
    """estimators.<E>.sensitivity.<constant>.<fault> and .tolerance for every shipped model (a
    short window here; the report's is one command period)."""
    spec = get_model(model)
    truth = idf.truth_trajectory(spec, idf.PAPER_COMMAND, 0.12, idf.truth_spec(spec))
    r = rob.robustness(spec, truth, idf.filter_tuning(spec), round(0.02 / spec.T),
                       round(0.1 / spec.T))
    faults = [q.fault for q in spec.parameters]
    assert r["constants"] and set(r["estimators"]) == {e.name for e in spec.bank}
    for e in r["estimators"].values():
        for c in r["constants"]:
            assert list(e["sensitivity"][c]) == faults and list(e["tolerance"][c]) == faults
            assert all(t >= 0 for t in e["tolerance"][c].values())
    tols = [x["tolerance"] for x in r["ranking"]]
    assert tols == sorted(tols)
    assert r["weakest"]["constant"] == r["ranking"][0]["constant"]       # no nonlinear check here


def test_unknown_constant_is_refused():
    spec = get_model("eha")
    truth = idf.truth_trajectory(spec, idf.PAPER_COMMAND, 0.02, idf.truth_spec(spec))
    with pytest.raises(ModelSpecError, match="no constant 'Area'"):
        rob.robustness(spec, truth, idf.filter_tuning(spec), 0, 100, constants=["Area"])
