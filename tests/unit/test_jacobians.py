"""The discrete model and its Jacobians against references that do not use CasADi.

* ``eha_linear``: the paper's eq. 2.3 written out in SymPy, its Jacobian checked symbolically
  against every entry of the paper's eq. 2.4, then both evaluated against the CasADi functions
  that are generated into C.
* ``eha``: the orifice, two-chamber and valve-lag model written out again in SymPy (unscaled) and
  compared with CasADi; central finite differences on the scaled model; the scaling identity
  ``F_scaled = S^-1 F_unscaled S``.
* The parameter set: hydraulic natural frequency and the paper's unit conversions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from modelgen import params
from modelgen.models import get_model
from modelgen.derive.symbolic import (discrete_model, measurement_scales, model_functions,
                               state_scales)

RTOL = 1e-12
N_POINTS = 12


# -- helpers -------------------------------------------------------------------------------------

def casadi_eval(spec, scaled, z, w, u, p):
    """f, w_next, F, h, H of the CasADi functions that codegen emits, as numpy arrays."""
    fns = model_functions(discrete_model(spec, scaled=scaled))
    f, w_next = fns["model_step"](z, w, u, p)
    F = fns["jacobian_F"](z, w, u, p)
    h, H = fns["measure"](z, p)
    return (np.array(f).ravel(), np.array(w_next).ravel(), np.array(F),
            np.array(h).ravel(), np.array(H))


def random_constants(spec, rng) -> np.ndarray:
    """The constants, each perturbed by up to +-20 %: the functions must read them from ``p``."""
    return np.array([c.value for c in spec.constants]) * rng.uniform(0.8, 1.2, len(spec.constants))


def random_state_si(spec, rng) -> np.ndarray:
    """A physical estimator state (x, v, Pm, Ksd, beta) in SI, inside the operating envelope."""
    v = spec.constant_values()
    return np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.3, 0.3), rng.uniform(-18e6, 18e6),
                     v["Ksd_nom"] * rng.uniform(0.3, 3.0), v["beta_nom"] * rng.uniform(0.3, 3.0)])


def random_valve_current(rng) -> float:
    """A spool current of either sign, at least 0.1 mA away from 0 (where sign() jumps)."""
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(1e-4, 0.02))


def max_rel(a, b) -> float:
    """max |a - b| / |b| over the entries where b != 0 (and exact agreement where b == 0)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    zero = b == 0
    assert np.all(a[zero] == 0), f"nonzero where the reference is exactly 0: {a[zero]}"
    return float(np.max(np.abs(a[~zero] - b[~zero]) / np.abs(b[~zero]), initial=0.0))


# -- eha_linear against the paper's eq. 2.3 / 2.4 ---------------------------------------------------

X1, X2, X3, X4, X5, I_C = sp.symbols("x1 x2 x3 x4 x5 i_c", real=True)
LT, M, A, VO, BEQ, C1G, C2G = sp.symbols("lT m A Vo beq C1g C2g", positive=True)
T_SYM = sp.Symbol("T", positive=True)
STATE_SYMS = (X1, X2, X3, X4, X5)

A21M = -1 / (M * LT**2)
A22 = -BEQ / M
A23 = A / M
A32M = -4 * A / VO
A33M = -4 * C2G / VO
B31M = 4 * C1G / VO

# The paper's eq. 2.3, noise-free, in SI: x4 = Ksd and x5 = beta are random walks.
PAPER_F = sp.Matrix([
    X1 + T_SYM * X2,
    T_SYM * A21M * X4 * X1 + (1 + T_SYM * A22) * X2 + T_SYM * A23 * X3,
    T_SYM * A32M * X5 * X2 + (1 + T_SYM * A33M * X5) * X3 + T_SYM * B31M * X5 * I_C,
    X4,
    X5,
])

# The paper's eq. 2.4, entry by entry (1-based as printed); all others are zero.
PAPER_PHI = {
    (1, 1): sp.Integer(1), (4, 4): sp.Integer(1), (5, 5): sp.Integer(1),
    (1, 2): T_SYM,
    (2, 1): T_SYM * A21M * X4,
    (2, 2): 1 + T_SYM * A22,
    (2, 3): T_SYM * A23,
    (2, 4): T_SYM * A21M * X1,
    (3, 2): T_SYM * A32M * X5,
    (3, 3): 1 + T_SYM * A33M * X5,
    (3, 5): T_SYM * (A32M * X2 + A33M * X3 + B31M * I_C),
}


def test_sympy_jacobian_of_eq_2_3_is_the_papers_eq_2_4():
    jac = PAPER_F.jacobian(STATE_SYMS)
    for i in range(5):
        for j in range(5):
            expected = PAPER_PHI.get((i + 1, j + 1), sp.Integer(0))
            assert sp.simplify(jac[i, j] - expected) == 0, \
                f"Phi{i + 1}{j + 1}: SymPy gives {jac[i, j]}, the paper {expected}"


@pytest.fixture(scope="module")
def linear_spec():
    return get_model("eha_linear")


def _paper_lambdas(spec):
    """eq. 2.3 and eq. 2.4 as numpy callables of (x1..x5, i_c, constants in spec order)."""
    const = [sp.Symbol(c.name, positive=True) for c in spec.constants]
    by_name = dict(zip([c.name for c in spec.constants], const))
    subs = {LT: by_name["lT"], M: by_name["m"], A: by_name["A"], VO: by_name["Vo"],
            BEQ: by_name["beq"], C1G: by_name["C1g"], C2G: by_name["C2g"], T_SYM: spec.T}
    args = (*STATE_SYMS, I_C, *const)
    phi = sp.zeros(5, 5)
    for (i, j), e in PAPER_PHI.items():
        phi[i - 1, j - 1] = e
    f = sp.lambdify(args, PAPER_F.subs(subs), "numpy")
    F = sp.lambdify(args, phi.subs(subs), "numpy")
    return f, F


def test_eha_linear_casadi_matches_the_papers_model_and_jacobian(linear_spec):
    spec = linear_spec
    assert [q.name for q in spec.estimator_states] == ["x", "v", "Pm", "Ksd", "beta"]
    assert [q.name for q in spec.inputs] == ["i_c"] and spec.input_states == ()
    f_paper, F_paper = _paper_lambdas(spec)
    rng = np.random.default_rng(20240611)
    worst_f = worst_F = 0.0
    for _ in range(N_POINTS):
        X = random_state_si(spec, rng)
        i_c = rng.uniform(-0.02, 0.02)
        p = random_constants(spec, rng)
        f, w_next, F, h, H = casadi_eval(spec, False, X, np.zeros(0), [i_c], p)
        f_ref = np.array(f_paper(*X, i_c, *p), dtype=float).ravel()
        F_ref = np.array(F_paper(*X, i_c, *p), dtype=float)
        worst_f = max(worst_f, max_rel(f, f_ref))
        worst_F = max(worst_F, max_rel(F, F_ref))
        assert w_next.shape == (0,)
        np.testing.assert_array_equal(h, [X[0], X[2]])
        np.testing.assert_array_equal(H, [[1, 0, 0, 0, 0], [0, 0, 1, 0, 0]])
    assert worst_f <= RTOL, f"f differs from eq. 2.3 by {worst_f:.2e} (relative)"
    assert worst_F <= RTOL, f"F differs from eq. 2.4 by {worst_F:.2e} (relative)"


# -- eha: orifice flow and valve lag ---------------------------------------------------------------

@pytest.fixture(scope="module")
def eha_spec():
    return get_model("eha")


def _eha_sympy(spec):
    """The ``eha`` model re-derived in SymPy (SI): f, w_next and df/dX, as numpy callables.

    Written from the model's equations, not from its code::

        x'   = v
        v'   = (-Ksd/lT^2 x - beq v + A Pm) / m
        Pm'  = 4 beta/Vo c(x) (C1g i_v sqrt(max(1 - sign(i_v) Pm/Ps, 1e-6)) - A v - C2g Pm)
        i_v' = wv (i_c - i_v)

    with the two-chamber stiffening ``c(x) = (Vo/4) (1/V1 + 1/V2)``, ``V1,2 = Vo/2 +- A x``
    (1 at mid-stroke), written here from the chamber volumes rather than in the model's
    ``1 / (1 - (2 A x / Vo)^2)`` form.
    """
    x, v, Pm, Ksd, beta, i_v, i_c = sp.symbols("x v Pm Ksd beta i_v i_c", real=True)
    c = {k.name: sp.Symbol(k.name, positive=True) for k in spec.constants}
    T = spec.T
    orifice = sp.sqrt(sp.Max(1 - sp.sign(i_v) * Pm / c["Ps"], sp.Float(1e-6)))
    V1, V2 = c["Vo"] / 2 + c["A"] * x, c["Vo"] / 2 - c["A"] * x
    chambers = c["Vo"] / 4 * (1 / V1 + 1 / V2)
    xdot = sp.Matrix([
        v,
        (-Ksd / c["lT"]**2 * x - c["beq"] * v + c["A"] * Pm) / c["m"],
        4 * beta / c["Vo"] * chambers * (c["C1g"] * i_v * orifice - c["A"] * v - c["C2g"] * Pm),
        0,
        0,
    ])
    X = sp.Matrix([x, v, Pm, Ksd, beta])
    f = X + T * xdot
    w_next = i_v + T * c["wv"] * (i_c - i_v)
    F = f.jacobian(X)
    args = (x, v, Pm, Ksd, beta, i_v, i_c, *[c[k.name] for k in spec.constants])
    return (sp.lambdify(args, f, "numpy"), sp.lambdify(args, w_next, "numpy"),
            sp.lambdify(args, F, "numpy"))


def _eha_points(spec, rng, n=N_POINTS):
    """Random points, plus two where the orifice floor binds (|Pm| beyond Ps on the loaded side)."""
    pts = []
    for _ in range(n):
        pts.append((random_state_si(spec, rng), random_valve_current(rng), rng.uniform(-0.02, 0.02),
                    random_constants(spec, rng)))
    for sgn in (1.0, -1.0):
        X = random_state_si(spec, rng)
        p = random_constants(spec, rng)
        X[2] = sgn * 1.2 * p[[c.name for c in spec.constants].index("Ps")]
        pts.append((X, sgn * 0.01, 0.005, p))
    return pts


def test_eha_unscaled_casadi_matches_sympy(eha_spec):
    spec = eha_spec
    assert [q.name for q in spec.input_states] == ["i_v"]
    f_ref_fn, w_ref_fn, F_ref_fn = _eha_sympy(spec)
    rng = np.random.default_rng(7)
    worst = {"f": 0.0, "w_next": 0.0, "F": 0.0}
    for X, i_v, i_c, p in _eha_points(spec, rng):
        f, w_next, F, h, H = casadi_eval(spec, False, X, [i_v], [i_c], p)
        args = (*X, i_v, i_c, *p)
        worst["f"] = max(worst["f"], max_rel(f, np.array(f_ref_fn(*args), float).ravel()))
        worst["w_next"] = max(worst["w_next"], max_rel(w_next, [float(w_ref_fn(*args))]))
        worst["F"] = max(worst["F"], max_rel(F, np.array(F_ref_fn(*args), float)))
        np.testing.assert_array_equal(H, [[1, 0, 0, 0, 0], [0, 0, 1, 0, 0]])
    for key, err in worst.items():
        assert err <= RTOL, f"{key}: CasADi and SymPy differ by {err:.2e} (relative)"


def test_orifice_term_changes_the_jacobian(eha_spec):
    """The eha model is not the linear one: dPm+/dPm carries the orifice slope (guards the test)."""
    X = random_state_si(eha_spec, np.random.default_rng(3))
    p = np.array([c.value for c in eha_spec.constants])
    _, _, F_pos, _, _ = casadi_eval(eha_spec, False, X, [0.01], [0.0], p)
    _, _, F_lin, _, _ = casadi_eval(get_model("eha_linear"), False, X, np.zeros(0), [0.0], p)
    assert abs(F_pos[2, 2] - F_lin[2, 2]) > 1e-6 * abs(F_lin[2, 2] - 1)
    assert F_pos[2, 4] != F_lin[2, 4]


def _central_difference(fn, z, step):
    """d fn / dz by central differences with per-column steps (the realised step is used)."""
    cols = []
    for j in range(len(z)):
        zp, zm = z.copy(), z.copy()
        zp[j] += step[j]
        zm[j] -= step[j]
        cols.append((fn(zp) - fn(zm)) / (zp[j] - zm[j]))
    return np.column_stack(cols)


def test_eha_scaled_jacobians_match_finite_differences(eha_spec):
    spec = eha_spec
    S = np.array(state_scales(spec))
    fns = model_functions(discrete_model(spec, scaled=True))
    rng = np.random.default_rng(11)
    worst_F = worst_H = 0.0
    for X, i_v, i_c, p in _eha_points(spec, rng):
        z = X / S
        step = 1e-5 * np.maximum(np.abs(z), 1.0)

        def f(zz):
            return np.array(fns["model_step"](zz, [i_v], [i_c], p)[0]).ravel()

        def h(zz):
            return np.array(fns["measure"](zz, p)[0]).ravel()

        F = np.array(fns["jacobian_F"](z, [i_v], [i_c], p))
        H = np.array(fns["measure"](z, p)[1])
        F_fd = _central_difference(f, z, step)
        H_fd = _central_difference(h, z, step)
        # Judged against F - I (the dynamics' part, T * S^-1 J S, entries 1e-5..1e-2), not F,
        # whose unit diagonal would hide errors; rounding of f(z +- step) gives ~1e-11 absolute.
        err_F = np.abs(F_fd - F) / (np.abs(F - np.eye(len(z))) + 1e-9)
        worst_F = max(worst_F, float(err_F.max()))
        worst_H = max(worst_H, float(np.abs(H_fd - H).max()))
        # the structural zeros are exact zeros both ways
        np.testing.assert_array_equal(F == 0, np.abs(F_fd) < 1e-12)
    assert worst_F < 1e-4, f"F vs central differences: worst {worst_F:.2e}"
    assert worst_H < 1e-9, f"H vs central differences: worst {worst_H:.2e}"


def test_scaled_model_is_the_unscaled_one_in_scaled_coordinates(eha_spec):
    spec = eha_spec
    S = np.array(state_scales(spec))
    My = np.array(measurement_scales(spec))
    np.testing.assert_array_equal(S, [1e-3, 0.1, 1e6, spec.constant("Ksd_nom").value,
                                      spec.constant("beta_nom").value])
    np.testing.assert_array_equal(My, [1e-3, 1e6])
    rng = np.random.default_rng(5)
    for X, i_v, i_c, p in _eha_points(spec, rng):
        fu, wu, Fu, hu, Hu = casadi_eval(spec, False, X, [i_v], [i_c], p)
        fs, ws, Fs, hs, Hs = casadi_eval(spec, True, X / S, [i_v], [i_c], p)
        np.testing.assert_allclose(fs, fu / S, rtol=RTOL, atol=0)
        np.testing.assert_array_equal(ws, wu)
        np.testing.assert_allclose(Fs, np.diag(1 / S) @ Fu @ np.diag(S), rtol=RTOL, atol=0)
        np.testing.assert_allclose(hs, hu / My, rtol=RTOL, atol=0)
        np.testing.assert_allclose(Hs, np.diag(1 / My) @ Hu @ np.diag(S), rtol=RTOL, atol=0)


# -- the parameter set -----------------------------------------------------------------------------

def test_hydraulic_natural_frequency_near_46_hz():
    v = {c.name: c.value for c in params.EHA_CONSTANTS}
    # oil-column stiffness 4 beta A^2 / Vo (both chambers, total volume Vo) plus the flex seal
    # Ksd / lT^2 at the rod, on the equivalent mass Jo / lT^2
    k = 4 * v["beta_nom"] * v["A"] ** 2 / v["Vo"] + v["Ksd_nom"] / v["lT"] ** 2
    f_ref = math.sqrt(k / v["m"]) / (2 * math.pi)
    f = params.hydraulic_natural_frequency_hz()
    assert f == pytest.approx(f_ref, rel=1e-12)
    assert 45.0 < f < 47.0, f"hydraulic natural frequency {f:.2f} Hz, expected near 46 Hz"
    assert v["m"] == pytest.approx(600.0 / 0.8**2, rel=1e-15)


def test_paper_unit_conversions():
    spec = get_model("eha")
    beta = spec.constant("beta_nom").value
    ksd = spec.constant("Ksd_nom").value
    assert f"{beta:.3e}" == "6.865e+08"        # 7000 kgf/cm^2 in Pa
    assert f"{ksd:.3e}" == "4.495e+05"         # 800 kgf*m/deg in N*m/rad
    assert beta == pytest.approx(7000 * 9.80665 / 1e-4, rel=1e-15)
    assert ksd == pytest.approx(800 * 9.80665 * 180 / math.pi, rel=1e-15)
    # the display factors give the paper's numbers back
    assert beta * spec.constant("beta_nom").display_factor == pytest.approx(7000.0, rel=1e-12)
    assert ksd * spec.constant("Ksd_nom").display_factor == pytest.approx(800.0, rel=1e-12)
    # the estimated parameters are scaled by their nominal values
    assert [q.scale for q in spec.parameters] == [ksd, beta]
