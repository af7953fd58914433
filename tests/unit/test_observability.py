"""The observability / identifiability / isolability report, checked against independent
computations: SymPy Lie derivatives typed from the equations, python-control's ``obsv`` on a
finite-difference linearisation, finite-difference Fisher information, the paper's D-matrix,
and deliberately unobservable variants of the model.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil

import control
import numpy as np
import pytest
import sympy as sp

from modelgen.analysis import identifiability as idf
from modelgen.analysis import observability as ob
from modelgen import cli as mcli
from modelgen.report import observability as obr
from modelgen.errors import ModelSpecError
from modelgen.analysis.isolability import fault_signature_matrix, isolability
from modelgen.models import get_model
from modelgen.spec import Estimator, Symbols
from modelgen.derive import symbolic

# a short report: 0.15 s run, 0.1 s window, a two-point sweep (the full one runs in the CLI test)
SMALL = ob.ReportOptions(duration=0.15, window_start=0.02, window=0.1, short_window=0.02,
                         rank_step=0.002, n_linear_points=4, n_generic=6,
                         sweep_amplitudes=(0.25,), sweep_omegas=(36.0,))
CHEAP = dataclasses.replace(SMALL, ekf=False, empirical=False, sweep_amplitudes=(),
                            sweep_omegas=(), n_linear_points=2)


@pytest.fixture(scope="module")
def eha():
    return get_model("eha")


@pytest.fixture(scope="module")
def report(eha):
    return ob.observability_report(eha, SMALL)


@pytest.fixture(scope="module")
def truth(eha):
    return idf.truth_trajectory(eha, SMALL.command, SMALL.duration)


def _no_beta(spec):
    """The model with beta removed from the dynamics (its nominal value used instead)."""
    return dataclasses.replace(
        spec, name="eha_no_beta",
        dynamics=lambda s: spec.dynamics(Symbols({**vars(s), "beta": s.beta_nom})))


# -- nonlinear rank --------------------------------------------------------------------------------

def test_codistribution_matches_sympy_lie_derivatives(eha):
    """The CasADi codistribution equals one built with SymPy from the equations typed by hand
    (valve lag augmented, i_c held; i_v > 0 so sign(i_v) = 1)."""
    c = eha.constant_values()
    S = [q.scale for q in eha.estimator_states]
    My = [m.scale for m in eha.measurements]
    z = sp.symbols("z0:5")
    iv, ic = sp.symbols("i_v i_c")
    x, v, Pm, Ksd, beta = [S[i] * z[i] for i in range(5)]
    A, Vo = c["A"], c["Vo"]
    stiff = 1 / (1 - (2 * A * x / Vo) ** 2)
    flow = c["C1g"] * iv * sp.sqrt(1 - Pm / c["Ps"])
    xdot = [v, (-Ksd / c["lT"] ** 2 * x - c["beq"] * v + A * Pm) / c["m"],
            4 * beta / Vo * stiff * (flow - A * v - c["C2g"] * Pm), 0, 0]
    drift = [xdot[i] / S[i] for i in range(5)] + [c["wv"] * (ic - iv)]
    zeta = list(z) + [iv]
    rows = []
    for h in (x / My[0], Pm / My[1]):
        L = h
        for _ in range(5):
            rows.append([sp.diff(L, zi) for zi in z])
            L = sum(sp.diff(L, zi) * fi for zi, fi in zip(zeta, drift))
    point, i_v, i_c = [7.0, 0.4, 2.5, 1.1, 0.9], 0.004, 0.006
    ref = np.array(sp.lambdify((z, iv, ic), rows, "math")(point, i_v, i_c), float)
    got = np.asarray(ob.lie_codistribution(eha)(point, i_v, i_c, idf.constant_vector(eha)))
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert np.max(np.abs(got - ref) / scale) < 1e-10
    for est in eha.bank:
        rows_e = ob.codistribution_rows(eha, est)
        assert ob.rank_summary(got[rows_e])["rank"] == ob.rank_summary(ref[rows_e])["rank"] == 5


def test_nonlinear_rank_full_on_trajectory_and_drops_at_rest(report):
    for name, e in report["estimators"].items():
        assert e["nonlinear_rank_generic"] == 5 and e["nonlinear_rank"] == 5, name
        assert e["observable"] is True
        rest = next(p for p in e["rank_drops"] if p["point"].startswith("rest"))
        assert rest["rank"] == 3          # both parameter columns vanish at equilibrium
        assert np.isfinite(e["condition_number"]) and e["condition_number"] >= 1
        # the SI matrix fails a plain rank test: it is not an observability statement
        assert e["nonlinear_rank_si"] < 5


def test_rank_summary_and_row_space():
    M = np.array([[1.0, 0, 0], [0, 1e-9, 0], [2.0, 0, 0]])
    assert ob.rank_summary(M)["rank"] == 2
    assert ob.rank_summary(M, equilibrate=False)["rank"] == 2
    assert ob.in_row_space(M, 1) and not ob.in_row_space(M, 2)
    assert ob.rank_summary(np.zeros((2, 3)))["condition_number"] == math.inf


# -- frozen linearisation --------------------------------------------------------------------------

def _fd_jacobian(spec, z, w, u):
    """d xdot / dz by central differences of the continuous dynamics (not ca.jacobian)."""
    dm = symbolic.discrete_model(spec, scaled=True)
    import casadi as ca
    f = ca.Function("xdot", [dm.z, dm.w, dm.u, dm.p], [dm.xdot])
    p = idf.constant_vector(spec)
    A = np.empty((spec.n_x, spec.n_x))
    for i in range(spec.n_x):
        h = 1e-6 * max(1.0, abs(z[i]))
        zp, zm = z.copy(), z.copy()
        zp[i] += h
        zm[i] -= h
        A[:, i] = (np.asarray(f(zp, w, u, p)) - np.asarray(f(zm, w, u, p))).ravel() / (2 * h)
    return A


def _rank(M):
    M = M[np.linalg.norm(M, axis=1) > 0]
    return np.linalg.matrix_rank(M / np.linalg.norm(M, axis=1, keepdims=True))


def test_linearised_rank_agrees_with_control_obsv(eha, report, truth):
    """At every reported point, control.obsv on an independent finite-difference A gives the
    report's rank: 5 with two outputs, 4 (= n - 1, PBH) with one."""
    H = np.zeros((2, 5))
    H[0, 0] = eha.states[0].scale / eha.measurements[0].scale
    H[1, 2] = eha.states[2].scale / eha.measurements[1].scale
    expected = {"E1": 5, "E2": 4, "E3": 4}
    for name, e in report["estimators"].items():
        rows = symbolic.measurement_indices(eha, Estimator(name, tuple(e["measurements"])))
        assert len(e["linearized_points"]) == SMALL.n_linear_points
        for pt in e["linearized_points"]:
            k = int(round(pt["t"] / eha.T))
            A = _fd_jacobian(eha, truth.z[k].copy(), truth.w[k], truth.u[k])
            ref = _rank(np.asarray(control.obsv(A, H[rows])))
            assert pt["rank"] == pt["rank_obsv"] == ref == expected[name], (name, pt["t"])
            assert pt["pbh_rank"] == expected[name]
        assert e["linearized_rank"] == expected[name]


# -- Gramians and Fisher information ---------------------------------------------------------------

def test_gramian_matches_empirical_gramian(report):
    for name, e in report["estimators"].items():
        lin, emp = e["gramian_min_singular_value"], e["empirical_gramian_min_singular_value"]
        assert lin > 0 and abs(emp - lin) <= 1e-4 * lin, name


def test_chunked_gramian_is_exact(eha, truth):
    mt = idf.model_trajectory(eha, truth)
    F, H = idf.linearisation(eha, mt)
    k0, n = 2000, 3000
    W1 = idf.window_gramians(F, H, k0, n, chunk=7)
    W2 = idf.window_gramians(F, H, k0, n, chunk=n)
    # plain sequential reference
    Phi = np.eye(eha.n_x)
    W3 = np.zeros_like(W1)
    for k in range(k0, k0 + n):
        for j in range(H.shape[1]):
            s = H[k, j] @ Phi
            W3[j] += np.outer(s, s)
        Phi = F[k] @ Phi
    for W in (W1, W2):
        assert np.allclose(W, W3, rtol=1e-9, atol=1e-9 * np.abs(W3).max())


def test_crlb_matches_finite_difference_fisher_information(eha, truth):
    """CRLB from the Phi products equals the one from finite-difference output sensitivities of
    the simulated model, inverted with numpy."""
    fns = symbolic.model_functions(symbolic.discrete_model(eha, scaled=True))
    p = idf.constant_vector(eha)
    mt = idf.model_trajectory(eha, truth)
    k0, n = 2000, 6000
    eps = 1e-5

    sim = fns["model_step"].mapaccum("sim", n - 1, 2, {})
    meas = fns["measure"].map(n)

    def outputs(z0):
        Z, _ = sim(z0, mt.w[k0], mt.u[k0:k0 + n - 1].T, p)
        y, _ = meas(np.hstack([z0[:, None], np.asarray(Z)]), p)
        return np.asarray(y).T                                 # (n, n_y)

    sens = np.stack([(outputs(mt.z[k0] + eps * e) - outputs(mt.z[k0] - eps * e)) / (2 * eps)
                     for e in np.eye(eha.n_x)], axis=-1)       # (n, n_y, n_x)
    F, H = idf.linearisation(eha, mt)
    W = idf.window_gramians(F, H, k0, n)
    noise = idf.noise_levels(eha)
    for est in eha.bank:
        rows = symbolic.measurement_indices(eha, est)
        r = np.array([(noise[eha.measurements[j].name] / eha.measurements[j].scale) ** 2
                      for j in rows])
        S = sens[:, rows, :]
        fim_fd = np.einsum("kyi,y,kyj->ij", S, 1 / r, S)
        ref = np.sqrt(np.diag(np.linalg.inv(fim_fd)))[3:]
        got = idf.parameter_rel_std(eha, idf.crlb_std(idf.estimator_gramian(eha, est, W, noise)))
        assert np.allclose(list(got.values()), ref, rtol=1e-3), est.name


def test_crlb_shrinks_as_sensor_noise_falls(eha, report):
    quiet = {m.name: m.noise_std / 4 for m in eha.measurements}
    low = ob.observability_report(eha, dataclasses.replace(CHEAP, noise_std=quiet))
    for name, e in report["estimators"].items():
        for f, v in e["crlb_rel_std"].items():
            w = low["estimators"][name]["crlb_rel_std"][f]
            assert w < v and w == pytest.approx(v / 4, rel=1e-6), (name, f)
    # one sensor quieter: only the estimators using it gain
    only_x = ob.observability_report(eha, dataclasses.replace(CHEAP, noise_std={"x": 1e-6}))
    e3 = only_x["estimators"]["E3"]["crlb_rel_std"]
    assert e3 == pytest.approx(report["estimators"]["E3"]["crlb_rel_std"], rel=1e-9)
    assert only_x["estimators"]["E2"]["crlb_rel_std"]["flex_seal"] < \
        report["estimators"]["E2"]["crlb_rel_std"]["flex_seal"]


def test_crlb_std_handles_singular_information():
    fim = np.diag([4.0, 1.0, 0.0])
    fim[0, 1] = fim[1, 0] = 1.0
    std = idf.crlb_std(fim)
    ref = np.sqrt(np.diag(np.linalg.inv(fim[:2, :2])))
    assert np.allclose(std[:2], ref) and std[2] == math.inf
    assert np.all(idf.crlb_std(np.ones((2, 2))) == math.inf)   # only the sum is determined


@pytest.mark.codegen
def test_model_side_truth_and_ekf_equal_the_generated_c(eha, truth):
    """The report's CasADi truth loop and EKF agree with the compiled runtime (noise-free truth;
    the same noisy record through both filters)."""
    if not any(shutil.which(c) for c in filter(None, [os.environ.get("CC"), "cc", "gcc", "clang"])):
        pytest.skip("no C compiler ($CC, cc, gcc or clang on PATH) to build generated/ with")
    from runtime.engine.bank import Bank
    from runtime.engine.truth import Truth
    n = truth.n_t
    c_truth = Truth("eha_truth")
    rec, _ = c_truth.run(c_truth.start(np.random.SeedSequence(1)), n, (0.5, 0.5, 18.0),
                         noise_std=np.zeros(len(c_truth.columns)))
    assert np.allclose(truth.y[:n, 0], rec[:, 0], rtol=0, atol=1e-12)        # m
    assert np.allclose(truth.y[:n, 1], rec[:, 1], rtol=0, atol=1e-3)         # Pa
    assert np.allclose(truth.u[:n, 0], rec[:, 2], rtol=0, atol=1e-15)        # A
    rng = np.random.default_rng(5)
    y = truth.y[:n] + rng.standard_normal((n, 2)) * [20e-6, 0.05e6]
    u = truth.u[:n]
    tuning = idf.filter_tuning(eha)
    bank = Bank("eha")
    bank_run = bank.run(u, y, keep_P=False)
    for e, est in enumerate(eha.bank):
        mine = idf.ekf_filter(eha, tuning, est, u, y)
        assert np.allclose(mine["z"], bank_run.z[:, e], rtol=1e-9, atol=1e-9), est.name


def test_ekf_spread_is_reported_and_small(report):
    for name, e in report["estimators"].items():
        assert not e["ekf_diverged"]
        for f in ("flex_seal", "bulk_modulus"):
            assert 0 < e["ekf_rel_std"][f] < 0.2, (name, f)
            assert abs(e["ekf_rel_bias"][f]) < 0.1, (name, f)
            assert 0 < e["ekf_rel_std_predicted"][f] < 0.3, (name, f)
    # where the data are rich (both sensors) the tracking filter stays above the bound for
    # constant parameters; where they are weak it leans on its prior (nominal = truth here)
    e1 = report["estimators"]["E1"]
    assert all(e1["ekf_rel_std"][f] > e1["crlb_rel_std"][f] for f in e1["crlb_rel_std"])


# -- deliberately unobservable variants -----------------------------------------------------------

def test_model_without_beta_in_the_dynamics_is_unobservable(eha, tmp_path):
    variant = _no_beta(eha)
    rc = mcli.observability(variant, json_path=str(tmp_path / "r.json"), options=CHEAP,
                out_stream=open(tmp_path / "stdout.txt", "w"))
    assert rc == 1
    r = json.loads((tmp_path / "r.json").read_text())
    for name, e in r["estimators"].items():
        assert e["nonlinear_rank_generic"] == 4 and e["nonlinear_rank"] == 4, name
        assert e["observable"] is False
        assert e["parameters_observable"] == {"flex_seal": True, "bulk_modulus": False}
        assert e["identifiable"]["bulk_modulus"] is False and e["identifiable"]["flex_seal"]
        assert e["crlb_rel_std"]["bulk_modulus"] is None       # unbounded
    sig = r["signature_matrix"]
    assert sig["matrix"][sig["faults"].index("bulk_modulus")] == [0] * 6
    assert r["detectable"]["bulk_modulus"] is False
    assert any("undetectable" in w for w in r["warnings"])


def test_zero_excitation_is_reported_unobservable(eha):
    r = ob.observability_report(eha, dataclasses.replace(CHEAP, command=idf.Command(0, 0, 18)))
    for e in r["estimators"].values():
        assert e["nonlinear_rank_generic"] == 5         # the model itself is observable ...
        assert e["nonlinear_rank"] == 3                 # ... but not at rest
        assert e["observable"] is False
        assert e["gramian_min_singular_value"] == pytest.approx(0, abs=1e-12)
        assert e["identifiable"] == {"flex_seal": False, "bulk_modulus": False}
        assert all(v == math.inf for v in e["crlb_rel_std"].values())
    assert json.loads(obr.to_json(r))["estimators"]["E1"]["crlb_rel_std"]["flex_seal"] is None


# -- a changed model: regenerated without code changes ---------------------------------------------

def test_changed_model_gives_a_new_report(eha, report, tmp_path):
    const = tuple(dataclasses.replace(c, value=c.value * 1.5) if c.name == "Vo" else c
                  for c in eha.constants)
    changed = dataclasses.replace(eha, name="eha_changed", constants=const,
                                  bank=(Estimator("E1", ("x", "pm")), Estimator("E3", ("pm",))))
    r = ob.observability_report(changed, CHEAP)
    assert list(r["estimators"]) == ["E1", "E3"]
    assert r["signature_matrix"]["flags"] == ["FS1", "FS2", "BM1", "BM2"]
    a32 = {c["name"]: c["value"] for c in r["physical_parameters"]["coefficients"]}["A32"]
    a32_base = {c["name"]: c["value"]
                for c in report["physical_parameters"]["coefficients"]}["A32"]
    assert a32 == pytest.approx(a32_base / 1.5)
    assert r["estimators"]["E3"]["crlb_rel_std"] != report["estimators"]["E3"]["crlb_rel_std"]
    # a user's model file works the same way
    f = tmp_path / "my_model.py"
    f.write_text("from modelgen.models.eha import make_eha\n"
                 "def model():\n    return make_eha('eha_user', orifice=False, valve_lag=False)\n")
    spec = mcli.resolve_model(str(f))
    assert spec.name == "eha_user"
    r2 = ob.observability_report(spec, CHEAP)
    assert r2["model"] == "eha_user" and "input states" not in r2["input_treatment"]
    assert r2["estimators"]["E2"]["linearized_rank"] == 4


# -- physical parameters and isolability -----------------------------------------------------------

def test_physical_parameters_from_coefficients(eha):
    ph = idf.physical_parameters(eha)
    coef = {c["name"]: c for c in ph["coefficients"]}
    v = eha.constant_values()
    assert coef["A21"]["value"] == pytest.approx(-v["Ksd_nom"] / (v["m"] * v["lT"] ** 2))
    assert coef["A32"]["exponents"] == {"beta": 1, "A": 1, "Vo": -1}
    assert coef["B31"]["value"] == pytest.approx(4 * v["beta_nom"] * v["C1g"] / v["Vo"])
    assert ph["recoverable_alone"] == []                  # everything only in combination
    assert {"beta": 1, "Vo": 1} in ph["invariant_scalings"]
    assert ["lT", "m"] in ph["augmented"]["Ksd"]["minimal_known_sets"]
    assert ["A", "Vo"] in ph["augmented"]["beta"]["minimal_known_sets"]
    assert "Ps" in ph["not_involved"] and "Ksd_nom" not in ph["not_involved"]


def test_signature_matrix_is_the_papers_dmatrix(eha, report):
    paper = {"lvdt": [1, 1, 0, 1, 1, 0], "pressure": [1, 0, 1, 1, 0, 1],
             "flex_seal": [1, 1, 1, 0, 0, 0], "bulk_modulus": [0, 0, 0, 1, 1, 1]}
    sig = report["signature_matrix"]
    assert sig["flags"] == ["FS1", "FS2", "FS3", "BM1", "BM2", "BM3"]
    assert dict(zip(sig["faults"], sig["matrix"])) == paper
    assert len(report["isolable_pairs"]) == 6 and report["not_isolable_pairs"] == []
    # E1 alone cannot tell its two sensors apart
    one = dataclasses.replace(eha, bank=eha.bank[:1])
    res = isolability(fault_signature_matrix(one))
    assert res["not_isolable_pairs"] == [["lvdt", "pressure"]]
    assert res["isolable"] == {"lvdt": False, "pressure": False, "flex_seal": True,
                               "bulk_modulus": True}
    assert any("not isolable" in w for w in res["warnings"])


# -- output ----------------------------------------------------------------------------------------

def test_json_and_markdown_outputs(report, tmp_path):
    written = obr.write_report(report, tmp_path / "o.json", tmp_path / "o.md")
    assert [p.name for p in written] == ["o.json", "o.md", "o_gramian.png"]
    assert (tmp_path / "o_gramian.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.json", "o.md", "o_gramian.png"]
    r = json.loads((tmp_path / "o.json").read_text())
    for e in r["estimators"].values():
        for key in ("measurements", "nonlinear_rank", "linearized_rank", "n_states", "observable",
                    "condition_number", "gramian_min_singular_value"):
            assert key in e
        for key in ("identifiable", "crlb_rel_std", "ekf_rel_std"):
            assert set(e[key]) == {"flex_seal", "bulk_modulus"}
    assert "signature_matrix" in r and "isolable_pairs" in r
    md = (tmp_path / "o.md").read_text()
    assert "![" in md and "o_gramian.png" in md and "| E3 |" in md


def test_bad_input_raises_model_spec_error(eha):
    with pytest.raises(ModelSpecError, match="does not fit"):
        ob.observability_report(eha, dataclasses.replace(CHEAP, window=1.0))
    with pytest.raises(ModelSpecError, match="unknown measurement"):
        ob.observability_report(eha, dataclasses.replace(CHEAP, noise_std={"q": 1.0}))
    with pytest.raises(ModelSpecError, match="truth"):
        ob.observability_report(dataclasses.replace(eha, truth=None), CHEAP)
    with pytest.raises(ModelSpecError, match="^model: expected one of ") as e:
        mcli.resolve_model("no_such_model")
    assert e.value.field == "model" and e.value.for_command_line().startswith("--model: ")


@pytest.mark.slow
def test_cli_reports_the_eha_bank(cli, tmp_path):
    # (no wall-time assertion: it took 30 s idle and 178 s with the machine at load 5; speed
    # targets are benchmark rows, not timed tests)
    proc = cli(["observability", "--model", "eha", "--json", str(tmp_path / "eha.json"),
                "--md", str(tmp_path / "eha.md"), "--simulate", "1"])
    assert proc.returncode == 0, proc.stderr
    r = json.loads((tmp_path / "eha.json").read_text())
    # the weakest constant checked by simulation with the compiled bank, the others not
    rb = r["robustness"]
    (checked,) = rb["simulated"]["checked"]
    sim = rb["per_constant"][checked]["simulated"]
    assert rb["per_constant"][checked]["tolerance"] == sim["tolerance"] > 0
    assert sim["flag"] and sim["runs"] >= 20
    assert sum("simulated" in v for v in rb["per_constant"].values()) == 1
    assert "by simulation" in (tmp_path / "eha.md").read_text()
    assert [e["linearized_rank"] for e in r["estimators"].values()] == [5, 4, 4]
    assert all(e["observable"] for e in r["estimators"].values())
    assert len(r["sweep"]) == 7
    assert (tmp_path / "eha_gramian.png").is_file()
    bad = cli(["observability", "--model", "nope"])
    assert bad.returncode == 2 and "--model" in bad.stderr
