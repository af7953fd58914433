"""The bank's fused steps (emitted by modelgen/emit/stepgen.py from the SX algorithm) against
CasADi's own evaluation of the same step functions, sample for sample, every measurement subset.

The reference is CasADi's virtual machine running ``ekf_step_function`` (no generated C), fed the
bank's own carried state rule (sample 0 initialises; sample k predicts with the input of k-1 and
updates with the channels of y[k] that are finite).  The emitted code folds scalings and
divisions by constants into per-call coefficients, so the two agree to rounding, not bit for bit.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from modelgen.derive.symbolic import (discrete_model, ekf_step_function, mask_members, masks,
                                      measurement_indices, model_functions)
from modelgen.emit.stepgen import c_operation, emit_step, literal
from modelgen.errors import ModelSpecError
from modelgen.models import get_model
from runtime.engine.bank import Bank

N = 240


def _data(spec, seed: int):
    """Inputs, and measurements from the model itself with noise and missing samples."""
    dm = discrete_model(spec, scaled=True)
    fns = model_functions(dm)
    rng = np.random.default_rng(seed)
    p = np.array([c.value for c in spec.constants])
    z = np.ones(spec.n_x) * 0.0
    z[len(spec.states):] = 1.0
    w = np.zeros(len(spec.input_states))
    t = np.arange(N) * spec.T
    n_u = len(spec.inputs)
    u = np.column_stack([0.02 * np.sin(2 * np.pi * (40 + 10 * i) * t) for i in range(n_u)])
    scale_y = np.array([m.scale for m in spec.measurements])
    y = np.empty((N, len(spec.measurements)))
    for k in range(N):
        h, _ = fns["measure"](z, p)
        y[k] = np.array(h).ravel() * scale_y * (1 + 1e-3 * rng.standard_normal(y.shape[1]))
        zn, wn = fns["model_step"](z, w, u[k], p)
        z, w = np.array(zn).ravel(), np.array(wn).ravel()
    missing = rng.random(y.shape) < 0.15
    y[missing] = np.nan
    return u, y, p


def _reference(spec, bank, u, y, p):
    """CasADi's evaluation of the step functions with the bank's sample rule."""
    dm = discrete_model(spec, scaled=True)
    cfg = bank.config
    big = 1e300
    lo, hi = np.clip(cfg.lo, -big, big), np.clip(cfg.hi, -big, big)
    out_z = np.full((N, len(spec.bank), spec.n_x), np.nan)
    out_P = np.full((N, len(spec.bank), spec.n_x, spec.n_x), np.nan)
    for e, est in enumerate(spec.bank):
        fs = {m: ekf_step_function(dm, est, m) for m in masks(est)}
        idx = measurement_indices(spec, est)
        z, P = cfg.z0[e].copy(), cfg.p0[e].copy()
        w = np.zeros(len(spec.input_states))
        u_prev = u[0]
        out_z[0, e], out_P[0, e] = z, P
        for k in range(1, N):
            mask = sum(1 << j for j, i in enumerate(idx) if np.isfinite(y[k, i]))
            yk = np.nan_to_num(y[k])      # absent channels are not read by their step
            res = fs[mask](z, P, w, u_prev, yk, p, cfg.q[e], cfg.r[e], lo, hi)
            z, P = np.array(res[0]).ravel(), np.array(res[1])
            w = np.array(res[2]).ravel()
            u_prev = u[k]
            out_z[k, e], out_P[k, e] = z, P
    return out_z, out_P


@pytest.mark.parametrize("model, seed", [("eha", 3), ("eha_current", 4), ("eha_leakage", 5)])
def test_emitted_steps_match_casadi_evaluation(needs_cc, model, seed):
    spec = get_model(model)
    bank = Bank(model)
    u, y, p = _data(spec, seed)
    run = bank.run(u, y, p=p)
    z_ref, P_ref = _reference(spec, bank, u, y, p)
    assert np.all(run.status == 0)
    # the data exercised every subset of every estimator
    for est in spec.bank:
        idx = measurement_indices(spec, est)
        seen = {sum(1 << j for j, i in enumerate(idx) if np.isfinite(y[k, i])) for k in range(1, N)}
        assert seen == set(masks(est)), (est.name, seen)
    dz = np.abs(run.z - z_ref) / np.maximum(np.abs(z_ref), 1e-3)
    sd = np.sqrt(np.abs(np.diagonal(P_ref, axis1=2, axis2=3)))
    dP = np.abs(run.P - P_ref) / np.maximum(sd[..., :, None] * sd[..., None, :], 1e-300)
    assert np.max(dz) < 1e-11 and np.max(dP) < 1e-11, (np.max(dz), np.max(dP))
    # and the filters moved: not two idle copies of z0
    assert np.max(np.abs(z_ref[-1] - bank.config.z0)) > 1e-6


def test_invariants_leave_the_sample_loop():
    """Divisions by constants become products with per-call coefficients."""
    spec = get_model("eha")
    dm = discrete_model(spec, scaled=True)
    est = spec.bank[0]
    mask = masks(est)[-1]
    f = ekf_step_function(dm, est, mask)
    code = emit_step(f, "t_e1_step_m3", mask_members(est, mask), measurement_indices(spec, est),
                     spec.n_x, len(spec.input_states))
    casadi_divisions = sum(f.instruction_id(k) == ca.OP_DIV for k in range(f.n_instructions()))
    step_divisions = code.step.count(" / ")
    assert casadi_divisions >= 10 and step_divisions <= 6, (casadi_divisions, step_divisions)
    assert "p[" not in code.step and "p[" in code.coef
    assert code.counts["per_sample"] < f.n_instructions()


def test_literals_and_operations():
    for v in (0.001, 1e300, -2.5, 3.0, 1e-7, 449503.72492957494):
        text = literal(v)
        assert float(text.strip("()")) == v
    assert literal(float("inf")) == "INFINITY"
    assert c_operation(ca.OP_FMIN, ["a", "1e+300"]) == "(a < 1e+300) ? a : 1e+300"
    assert c_operation(ca.OP_FMAX, ["a", "c[2]"]) == "fmax(a, c[2])"
    with pytest.raises(ModelSpecError, match="OP_"):
        c_operation(ca.OP_ERFINV, ["a"])


def test_positive_definite_test_agrees_with_numpy_cholesky(needs_cc):
    """The written-out LDL' pivot test marks exactly the matrices numpy cannot factor."""
    bank = Bank("eha")
    n_x, n_est = bank.dims["n_x"], bank.dims["n_est"]
    rng = np.random.default_rng(7)
    u = np.zeros((1, bank.dims["n_u"]))
    y = np.zeros((1, bank.dims["n_y"]))
    verdicts = []
    for trial in range(40):
        Q, _ = np.linalg.qr(rng.standard_normal((n_x, n_x)))
        eig = 10.0 ** rng.uniform(-8, 1, n_x)
        if trial % 2:
            eig[rng.integers(n_x)] *= -1e-3 if trial % 4 == 1 else -1.0
        P = Q @ np.diag(eig) @ Q.T
        P = 0.5 * (P + P.T)
        try:
            np.linalg.cholesky(P)
            pd = True
        except np.linalg.LinAlgError:
            pd = False
        verdicts.append(pd)
        expected = 0 if pd else bank.manifest["status_bits"]["not_positive_definite"]
        e = trial % n_est           # one sample at the global sample that tests estimator e
        st = bank.initial_state(P0=np.broadcast_to(P, (n_est, n_x, n_x)))
        st[:, bank.layout["k"]] = e * bank.manifest["positive_definite_stride_samples"]
        run = bank.run(u, y, state=st, decimate=1)     # its first sample: the test runs on P0
        assert run.status[e] == expected, (trial, eig, run.status)
    assert 10 < sum(verdicts) < 30


def test_positive_definiteness_is_tested_every_declared_sample_whatever_the_chunks(needs_cc):
    """An indefinite covariance with positive variances (which the per-sample checks cannot see)
    is caught at the estimator's first test at or after the start: estimator e is tested at the
    global samples e * stride modulo n_est * stride (the manifest's interval), with any
    decimation of the histories and any split of the run into calls."""
    bank = Bank("eha")
    n_x, n_est, lay = bank.dims["n_x"], bank.dims["n_est"], bank.layout
    every = bank.manifest["positive_definite_test_every_samples"]
    stride = bank.manifest["positive_definite_stride_samples"]
    assert every == stride * n_est == 48
    P = np.array(bank.config.p0[0]).reshape(n_x, n_x).copy()
    P[3, 4] = P[4, 3] = 1.5 * np.sqrt(P[3, 3] * P[4, 4])      # correlation 1.5: indefinite
    assert np.all(np.diag(P) > 0) and np.linalg.eigvalsh(P)[0] < 0
    n = 2 * every + 5
    u, y = np.zeros((n, bank.dims["n_u"])), np.zeros((n, bank.dims["n_y"]))
    bit = bank.manifest["status_bits"]["not_positive_definite"]
    for k0, decimate, split in [(5, 7, 13), (5, 1, every), (5, 1000, n), (every + 1, 3, 10)]:
        st = bank.initial_state(P0=np.broadcast_to(P, (n_est, n_x, n_x)))
        st[:, lay["k"]] = k0
        runs = [bank.run(u[a:b], y[a:b], state=st, decimate=decimate, keep_P=False)
                for a, b in ((0, split), (split, n)) if b > a]
        # estimator e: the first k >= k0 with k = e * stride (mod every), by hand
        expected = [next(k for k in range(k0, k0 + every) if k % every == e * stride)
                    for e in range(n_est)]
        assert np.all(runs[-1].status == bit), (k0, decimate, split)
        assert list(runs[-1].diverged_k) == expected, (k0, decimate, split)


def test_cached_coefficients_follow_the_inputs(needs_cc):
    """The state caches the steps' coefficients; new constants or tuning recompute them."""
    spec = get_model("eha")
    bank = Bank("eha")
    u, y, p = _data(spec, 8)
    lay = bank.layout
    have = [e * lay["length"] + lay["coef_have"] for e in range(bank.dims["n_est"])]
    p2 = bank.constants(**{spec.constants[0].name: spec.constants[0].value * 1.2})
    a = bank.initial_state()
    bank.run(u[:120], y[:120], state=a, p=p)
    assert np.all(a.reshape(-1)[have] > 0)            # coefficients cached
    b, c = a.copy(), a.copy()
    b.reshape(-1)[have] = 0.0                         # forgotten: recomputed from p2
    run_a = bank.run(u[120:], y[120:], state=a, p=p2)
    run_b = bank.run(u[120:], y[120:], state=b, p=p2)
    run_c = bank.run(u[120:], y[120:], state=c, p=p)
    np.testing.assert_array_equal(run_a.z, run_b.z)
    assert np.max(np.abs(run_a.z - run_c.z)) > 1e-9   # p2 mattered
