"""A bank generated for another sample period (``--sample-period``, ``modelgen.variant``): the
discrete map it uses, its exact Jacobian, its accuracy against a fine integration of the same
continuous model, and the variant machinery (the shipped period is the shipped bank, byte for
byte)."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from modelgen.derive.symbolic import discrete_model, model_functions
from modelgen.errors import ModelSpecError
from modelgen.models import get_model
from modelgen.variant import (choose_discretisation, fastest_dynamics, parse_period,
                              variant_folder, with_period)
from runtime.contract.loader import generated_dir


def _step(spec):
    return model_functions(discrete_model(spec))["model_step"]


def _point(spec):
    """A point off the nominal (every state nonzero, the valve moving) and its arguments."""
    z = np.array([1.3, -0.4, 2.1, 1.2, 0.8])[:spec.n_x]
    w = np.full(len(spec.input_states), 1.5e0)
    u = np.array([2.5e-3])
    p = np.array([c.value for c in spec.constants])
    return z, w, u, p


@pytest.mark.parametrize("method", ["rk4:2", "euler:3", "rk4:1"])
def test_jacobian_is_exact_for_the_sub_stepped_map(method):
    """F of the generated map against central finite differences of that same map."""
    spec = with_period(get_model("eha"), 1e-3, method)
    dm = discrete_model(spec)
    F = ca.Function("F", [dm.z, dm.w, dm.u, dm.p], [dm.F])
    step = _step(spec)
    z, w, u, p = _point(spec)
    got = np.array(F(z, w, u, p))
    fd = np.empty_like(got)
    for j in range(spec.n_x):
        h = 1e-6 * max(1.0, abs(z[j]))
        zp, zm = z.copy(), z.copy()
        zp[j] += h
        zm[j] -= h
        fd[:, j] = (np.array(step(zp, w, u, p)[0]).ravel()
                    - np.array(step(zm, w, u, p)[0]).ravel()) / (2 * h)
    np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-8)


def test_jacobian_of_the_linear_model_is_the_rk4_polynomial():
    """Hand derivation: for the linear model (x, v, Pm linear for fixed Ksd, beta) one RK4 step
    of h is ``R(hA) = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24``, N steps ``R(hA)^N``: the
    physical block of F, with A the continuous Jacobian."""
    spec = with_period(get_model("eha_linear"), 1e-3, "rk4:3")
    dm = discrete_model(spec)
    z, w, u, p = _point(spec)
    A = np.array(ca.Function("A", [dm.z, dm.w, dm.u, dm.p],
                             [ca.jacobian(dm.xdot, dm.z)])(z, w, u, p))[:3, :3]
    hA = A * spec.T / 3
    R = np.eye(3) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    F = np.array(ca.Function("F", [dm.z, dm.w, dm.u, dm.p], [dm.F])(z, w, u, p))
    np.testing.assert_allclose(F[:3, :3], np.linalg.matrix_power(R, 3), rtol=1e-12, atol=1e-14)
    # the parameters stay random walks: their rows are the identity
    np.testing.assert_array_equal(F[3:, 3:], np.eye(2))


def _trajectory(spec, duration=0.2):
    """Open loop from rest under a 20 Hz, 4 mA coil current: (n, n_x) scaled states."""
    step = _step(spec)
    p = [c.value for c in spec.constants]
    z, w = np.array([0.0, 0.0, 0.0, 1.0, 1.0]), np.zeros(len(spec.input_states))
    out = [z]
    for k in range(int(round(duration / spec.T))):
        z, w = step(z, w, [4e-3 * np.sin(2 * np.pi * 20 * k * spec.T)], p)
        z, w = np.array(z).ravel(), np.array(w).ravel()
        out.append(z)
    return np.array(out)


@pytest.mark.parametrize("T", [1e-4, 1e-3])
def test_the_chosen_discretisation_is_accurate_against_a_fine_integration(T):
    """The chosen map (RK4, sub-steps from the fastest dynamics) against RK4 with 50 sub-steps
    per sample (the fine truth of the same continuous model): at 10 kHz and 1 kHz the largest
    error is below 1e-4 of each physical state's range (measured: 1.6e-7 and 1.9e-5, Pm); the
    paper's Euler at 10 us is 2.4e-3 off the same reference, and Euler at T 2.4e-2 (10 kHz) and
    0.33 (1 kHz) -- why a longer period gets RK4."""
    base = get_model("eha")
    ref = _trajectory(with_period(base, T, "rk4:50"))
    got = _trajectory(with_period(base, T))
    span = np.abs(ref).max(axis=0)[:3]
    assert (np.abs(got - ref).max(axis=0)[:3] / span).max() < 1e-4
    euler = _trajectory(with_period(base, T, "euler:1"))
    assert (np.abs(euler - ref).max(axis=0)[:3] / span).max() > 1e-2


def test_sub_steps_follow_the_fastest_dynamics():
    """eha's fastest mode is the valve lag wv = 503 rad/s: RK4 x 1 up to h * rho = 0.5 (1 ms
    needs 2); eha_valve2's valve near 2,770 rad/s needs 6 at 1 kHz; the declared period keeps
    the declared Euler."""
    eha = get_model("eha")
    assert fastest_dynamics(eha) == pytest.approx(eha.constant("wv").value, rel=1e-9)
    assert [choose_discretisation(eha, T) for T in (1e-5, 1e-4, 5e-4, 1e-3)] == \
        ["euler", "rk4:1", "rk4:1", "rk4:2"]
    assert choose_discretisation(get_model("eha_valve2"), 1e-3) == "rk4:6"


def test_the_shipped_period_is_the_shipped_bank_byte_for_byte():
    folder = variant_folder("eha", sample_period=1e-5)
    for f in sorted((generated_dir() / "eha").iterdir()):
        assert (folder / f.name).read_bytes() == f.read_bytes(), f.name


def test_a_period_variant_names_its_period(tmp_path):
    folder = variant_folder("eha", sample_period="5e-4")
    m = json.loads((folder / "manifest.json").read_text())
    assert m["T"] == 5e-4 and m["discretisation"] == "rk4:1"
    assert m["sample_period"] == {"T": 5e-4, "declared_T": 1e-5, "discretisation": "rk4:1",
                                  "rate_hz": 2000.0, "fastest_rad_s": 503.0}
    assert "(sample period 0.0005 s)" in (folder / "eha.h").read_text()
    again = variant_folder("eha", sample_period="5e-4:rk4:2")
    assert again != folder and json.loads((again / "manifest.json").read_text())[
        "discretisation"] == "rk4:2"


@pytest.mark.parametrize("text, msg", [("0", "0 < S <= 1"), ("fast", "0 < S <= 1"),
                                       ("1e-4:midpoint", "expected one of euler, rk4")])
def test_bad_periods_are_refused_naming_the_option(text, msg):
    # the library names its argument; the command line shows the option
    with pytest.raises(ModelSpecError, match="^sample_period: ") as e:
        parse_period(text)
    assert msg in str(e.value)
    assert e.value.for_command_line().startswith("--sample-period: ")
