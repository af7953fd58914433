"""The model a calibration fits: the estimator's continuous-time dynamics with every augmented
parameter held at its nominal constant, as CasADi functions of (state, input, constants) in SI,
integrated by RK4 over a shooting interval; and the range each constant may be fitted in."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...spec import ModelSpec, Symbols


@dataclass
class _Model:
    spec: ModelSpec
    names: list[str]           # integrated states: physical states then input states
    scales: np.ndarray         # their scales
    n_phys: int
    const_names: list[str]
    const_scales: np.ndarray
    ode: ca.Function           # (s SI, u, p SI) -> sdot SI
    out: ca.Function           # (s SI, p SI) -> y SI
    sigma: np.ndarray          # declared per-sample noise std of each measurement


def _const_scale(c) -> float:
    if c.value != 0:
        return abs(c.value)
    if c.calibrate is not None:
        return max(abs(c.calibrate[0]), abs(c.calibrate[1])) / 10 or 1.0
    return 1.0


def _model(spec: ModelSpec) -> _Model:
    phys = list(spec.states)
    inst = list(spec.input_states)
    names = [q.name for q in phys + inst]
    s = ca.SX.sym("s", len(names))
    u = ca.SX.sym("u", len(spec.inputs))
    p = ca.SX.sym("p", len(spec.constants))
    const_index = {c.name: i for i, c in enumerate(spec.constants)}
    sym = {n: s[i] for i, n in enumerate(names)}
    sym.update({q.name: p[const_index[q.nominal]] for q in spec.parameters})
    sym.update({q.name: u[i] for i, q in enumerate(spec.inputs)})
    sym.update({c.name: p[i] for i, c in enumerate(spec.constants)})
    ns = Symbols(sym)
    dyn = spec.dynamics(ns)
    rates = [dyn[q.name] for q in phys]
    if inst:
        idyn = spec.input_dynamics(ns)
        rates += [idyn[q.name] for q in inst]
    meas = spec.measure(ns)
    y = [meas[m.name] for m in spec.measurements]
    return _Model(spec, names, np.array([q.scale for q in phys + inst]), len(phys),
                  [c.name for c in spec.constants],
                  np.array([_const_scale(c) for c in spec.constants]),
                  ca.Function("ode", [s, u, p], [ca.vertcat(*rates)]),
                  ca.Function("out", [s, p], [ca.vertcat(*y)]),
                  np.array([max(m.noise_std, 1e-12 * m.scale) for m in spec.measurements]))


def _interval(md: _Model, M: int, h: float, sub: int) -> ca.Function:
    """RK4 over M grid steps from scaled node state; returns (end state scaled, outputs matched
    to the M measurement blocks of the interval, in SI)."""
    n_s, n_u, n_p = len(md.names), len(md.spec.inputs), len(md.const_names)
    z = ca.SX.sym("z", n_s)
    U = ca.SX.sym("U", n_u, M)
    q = ca.SX.sym("q", n_p)                    # scaled constants
    S = ca.DM(md.scales)
    p = ca.DM(md.const_scales) * q

    def f(a, uj):
        return md.ode(a, uj, p)
    x = S * z
    ys = [md.out(x, p)]
    for j in range(M):
        k1 = f(x, U[:, j])
        k2 = f(x + h / 2 * k1, U[:, j])
        k3 = f(x + h / 2 * k2, U[:, j])
        k4 = f(x + h * k3, U[:, j])
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(md.out(x, p))
    a = (sub + 1) / (2 * sub)                  # mean offset of the block's samples
    Yhat = ca.horzcat(*[(1 - a) * ys[j] + a * ys[j + 1] for j in range(M)])
    return ca.Function("interval", [z, U, q], [x / S, Yhat])


def _bounds(spec: ModelSpec) -> dict[str, tuple[float, float]]:
    """The range each constant may be fitted in (SI): its declared ``calibrate`` range, and for
    an augmented parameter's nominal its healthy range (:meth:`ModelSpec.baseline_bounds`)."""
    out = {c.name: tuple(c.calibrate) for c in spec.constants if c.calibrate is not None}
    out.update(spec.baseline_bounds())
    return out
