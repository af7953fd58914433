"""Symbolic derivations from a :class:`~modelgen.spec.ModelSpec`: the discrete model, its exact
Jacobians, and the EKF step of each estimator, all as CasADi SX functions.

Coordinates
-----------
The estimator state is the *scaled* vector ``z = X / S`` (``S`` the declared scales) so that every
entry is O(1); measurements are scaled by their own scales.  Inputs, input states and constants stay
in SI.  ``scaled=False`` gives the same model in SI (used by the Jacobian cross-checks).

Discretisation (forward Euler, the paper's eq. 2.3, the shipped ``"euler"``)::

    X[k+1] = X[k] + T * fc(X[k], w[k], u[k], p)          parameters: theta[k+1] = theta[k]
    w[k+1] = w[k] + T * g(w[k], u[k], p)                  (known input dynamics)

A bank generated for a longer period (``modelgen.variant``, ``--sample-period``) may take
``"euler:N"`` or ``"rk4:N"``: N explicit Euler or classical RK4 steps of ``T / N`` per sample on
``(X, w)`` jointly, ``u`` held; ``F`` is the exact Jacobian of that composed map.

EKF step (predict with the previous input, update with the current sample)::

    z- = f(z, w, u, p)            F = df/dz (z, w, u, p)        P- = F P F' + diag(q)
    nu = y_M / s_M - h_M(z-)      H = dh_M/dz (z-)              S  = H P- H' + diag(r_M)
    K' = S \\ (H P-)  (Cholesky)   z+ = clip(z- + K nu, lo, hi)
    P+ = (I - K H) P- (I - K H)' + K diag(r_M) K'   (Joseph form)
    nis = nu' S^-1 nu

``M`` is a subset of the estimator's measurements (those present at this sample); the empty subset
is a pure prediction.  Only the upper triangle of the incoming P is read and only the upper
triangles of P- and P+ are computed (then mirrored), so P stays exactly symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import casadi as ca

from ..spec import Estimator, ModelSpec, Symbols, parse_discretisation


@dataclass(frozen=True)
class DiscreteModel:
    """Symbols and expressions of a model's discrete-time form (scaled or SI)."""

    spec: ModelSpec
    scaled: bool
    z: ca.SX          # (n_x,) estimator state
    w: ca.SX          # (n_w,) input states (SI)
    u: ca.SX          # (n_u,) inputs (SI)
    p: ca.SX          # (n_p,) constants (SI)
    xdot: ca.SX       # (n_x,) continuous-time derivative in the same coordinates as z
    f: ca.SX          # (n_x,) z[k+1]
    w_next: ca.SX     # (n_w,)
    h: ca.SX          # (n_y,) every measurement, in the same scaling as z
    F: ca.SX          # (n_x, n_x) df/dz
    H: ca.SX          # (n_y, n_x) dh/dz


def _vector(name: str, n: int) -> ca.SX:
    return ca.SX.sym(name, n) if n else ca.SX(0, 1)


def state_scales(spec: ModelSpec) -> list[float]:
    """The scale of every estimator state (physical states, then parameters), SI per scaled
    unit."""
    return [q.scale for q in spec.estimator_states]


def measurement_scales(spec: ModelSpec) -> list[float]:
    """The scale of every measurement, SI per scaled unit, in declaration order."""
    return [m.scale for m in spec.measurements]


def discrete_model(spec: ModelSpec, scaled: bool = True) -> DiscreteModel:
    """Build the discrete model of ``spec`` with its exact Jacobians."""
    n_x = spec.n_x
    z = ca.SX.sym("z", n_x)
    w = _vector("w", len(spec.input_states))
    u = _vector("u", len(spec.inputs))
    p = _vector("p", len(spec.constants))
    S = ca.DM(state_scales(spec)) if scaled else ca.DM.ones(n_x)
    X = S * z
    sym = {q.name: X[i] for i, q in enumerate(spec.estimator_states)}
    sym.update({q.name: w[i] for i, q in enumerate(spec.input_states)})
    sym.update({q.name: u[i] for i, q in enumerate(spec.inputs)})
    sym.update({c.name: p[i] for i, c in enumerate(spec.constants)})
    s = Symbols(sym)
    dyn = spec.dynamics(s)
    _check_keys(spec, "dynamics", dyn, [q.name for q in spec.states])
    xdot_phys = ca.vertcat(*[dyn[q.name] for q in spec.states],
                           *[ca.SX(0) for _ in spec.parameters])
    xdot = xdot_phys * (1 / S)          # multiplication by constants: no division at run time
    if spec.input_states:
        gdyn = spec.input_dynamics(s)
        _check_keys(spec, "input_dynamics", gdyn, [q.name for q in spec.input_states])
        wdot = ca.vertcat(*[gdyn[q.name] for q in spec.input_states])
    else:
        wdot = ca.SX(0, 1)
    method, n_sub = parse_discretisation(spec.discretisation)
    if method == "euler" and n_sub == 1:       # the paper's eq. 2.3, as shipped
        f = z + spec.T * xdot
        w_next = w + spec.T * wdot if spec.input_states else ca.SX(0, 1)
    else:
        f, w_next = _integrate((z, w, u, p), xdot, wdot, spec.T, method, n_sub)
    meas = spec.measure(s)
    _check_keys(spec, "measure", meas, [m.name for m in spec.measurements])
    My = ca.DM(measurement_scales(spec)) if scaled else ca.DM.ones(len(spec.measurements))
    h = ca.vertcat(*[meas[m.name] for m in spec.measurements]) * (1 / My)
    F = ca.densify(ca.jacobian(f, z))
    H = ca.densify(ca.jacobian(h, z))
    return DiscreteModel(spec, scaled, z, w, u, p, xdot, f, w_next, h, F, H)


def _integrate(args, xdot, wdot, T: float, method: str, n_sub: int):
    """``(z, w)`` after one sample of ``n_sub`` explicit steps of ``T / n_sub`` (``euler`` or
    classical ``rk4``), the inputs held: the discrete map whose exact Jacobian the EKF uses.

    The continuous right-hand sides ``xdot(z, w, u, p)`` and ``wdot(w, u, p)`` are evaluated at
    the stages by substitution, so ``jacobian(f, z)`` is the derivative of this map itself.
    """
    z, w, u, p = args
    n_w = w.shape[0]
    rhs = ca.Function("rhs", [z, w, u, p], [xdot, wdot if n_w else ca.SX(0, 1)])
    h = T / n_sub
    zk, wk = z, w

    def ev(za, wa):
        a, b = rhs(za, wa, u, p)
        return a, b
    for _ in range(n_sub):
        if method == "euler":
            a, b = ev(zk, wk)
            zk, wk = zk + h * a, (wk + h * b if n_w else wk)
            continue
        k1, l1 = ev(zk, wk)
        k2, l2 = ev(zk + h / 2 * k1, wk + h / 2 * l1 if n_w else wk)
        k3, l3 = ev(zk + h / 2 * k2, wk + h / 2 * l2 if n_w else wk)
        k4, l4 = ev(zk + h * k3, wk + h * l3 if n_w else wk)
        zk = zk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if n_w:
            wk = wk + h / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
    return zk, (wk if n_w else ca.SX(0, 1))


def _check_keys(spec, what, got, expected):
    from ..errors import ModelSpecError
    if sorted(got) != sorted(expected):
        raise ModelSpecError(f"{spec.name}.{what}: expected expressions for {sorted(expected)}, "
                             f"got {sorted(got)}")


def model_functions(dm: DiscreteModel) -> dict[str, ca.Function]:
    """CasADi functions of the discrete model: step, Jacobians and measurements."""
    pre = dm.spec.name
    return {
        "model_step": ca.Function(f"{pre}_model_step", [dm.z, dm.w, dm.u, dm.p],
                                  [dm.f, dm.w_next], ["z", "w", "u", "p"], ["z_next", "w_next"]),
        "jacobian_F": ca.Function(f"{pre}_jacobian_F", [dm.z, dm.w, dm.u, dm.p], [dm.F],
                                  ["z", "w", "u", "p"], ["F"]),
        "measure": ca.Function(f"{pre}_measure", [dm.z, dm.p], [dm.h, dm.H],
                               ["z", "p"], ["y", "H"]),
    }


def congruence(A: ca.SX, P: ca.SX, add: ca.SX) -> ca.SX:
    """``A P A' + add`` for symmetric ``P`` and ``add``: only the upper triangle is computed and it
    is mirrored, so the result is exactly symmetric and costs about half the products."""
    n = A.shape[0]
    AP = A @ P
    out = ca.SX(n, n)
    for i in range(n):
        for j in range(i, n):
            v = ca.dot(AP[i, :].T, A[j, :].T) + add[i, j]
            out[i, j] = v
            out[j, i] = v
    return out


def chol_solve(S: ca.SX, B: ca.SX) -> tuple[ca.SX, ca.SX, list]:
    """Solve ``S X = B`` for symmetric positive definite ``S`` by an explicit Cholesky factor.

    Returns ``(X, L, inv_diag)`` with ``S = L L'`` and ``inv_diag[i] = 1 / L[i, i]``.  Written
    out (no inverse of S) so that the generated code is straight-line and stable for the small
    innovation covariances of a bank; each diagonal is divided once and multiplied thereafter
    (a division costs several multiplications).
    """
    n = S.shape[0]
    L = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    inv = [ca.SX(0)] * n
    for i in range(n):
        for j in range(i + 1):
            acc = S[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))
            if i == j:
                L[i][i] = ca.sqrt(acc)
                # fmin keeps CasADi from folding x * (1 / L) back into x / L (one division, not many)
                inv[i] = ca.fmin(1 / L[i][i], 1e300)
            else:
                L[i][j] = acc * inv[j]
    Lm = ca.SX(n, n)
    for i in range(n):
        for j in range(i + 1):
            Lm[i, j] = L[i][j]
    cols = []
    for c in range(B.shape[1]):
        yv = forward_substitution(L, inv, [B[i, c] for i in range(n)])
        xv = [None] * n
        for i in reversed(range(n)):
            xv[i] = (yv[i] - sum((L[k][i] * xv[k] for k in range(i + 1, n)), ca.SX(0))) * inv[i]
        cols.append(ca.vertcat(*xv))
    return ca.horzcat(*cols), Lm, (L, inv)


def forward_substitution(L, inv, b) -> list:
    """``L y = b`` with ``inv[i] = 1 / L[i][i]`` (also the whitening of an innovation)."""
    yv = []
    for i in range(len(b)):
        yv.append((b[i] - sum((L[i][k] * yv[k] for k in range(i)), ca.SX(0))) * inv[i])
    return yv


def measurement_indices(spec: ModelSpec, est: Estimator) -> list[int]:
    """Indices into the model's measurements of the measurements estimator ``est`` uses."""
    names = [m.name for m in spec.measurements]
    return [names.index(m) for m in est.measurements]


def masks(est: Estimator) -> list[int]:
    """Every subset of the estimator's measurements as a bit mask (bit j: its j-th measurement)."""
    return list(range(2 ** len(est.measurements)))


def mask_members(est: Estimator, mask: int) -> list[int]:
    """Indices into ``est.measurements`` of the measurements present in the bit mask ``mask`` (bit
    j: measurement j)."""
    return [j for j in range(len(est.measurements)) if mask >> j & 1]


def ekf_step_function(dm: DiscreteModel, est: Estimator, mask: int) -> ca.Function:
    """The fused predict + update step of ``est`` with the measurements in ``mask`` present.

    Inputs ``z (n_x), P (n_x, n_x; upper triangle read), w (n_w), u (n_u), y (n_y, SI, all model
    measurements), p (n_p), q (n_x), r (n_y), lo (n_x), hi (n_x)``; outputs ``z_new, P_new,
    w_next, nu (n_m), S (n_m, n_m), nis`` where ``n_m`` counts the members of the estimator's
    full measurement set (entries absent from ``mask`` are returned as zero).
    """
    spec = dm.spec
    n_x, n_y = spec.n_x, len(spec.measurements)
    Pin = ca.SX.sym("P", n_x, n_x)
    P = ca.SX(n_x, n_x)
    for i in range(n_x):
        for j in range(i, n_x):
            P[i, j] = Pin[i, j]
            P[j, i] = Pin[i, j]
    y = ca.SX.sym("y", n_y)
    q = ca.SX.sym("q", n_x)
    r = ca.SX.sym("r", n_y)
    lo = ca.SX.sym("lo", n_x)
    hi = ca.SX.sym("hi", n_x)

    zp = dm.f
    Pp = congruence(dm.F, P, ca.diag(q))
    idx_all = measurement_indices(spec, est)
    members = mask_members(est, mask)
    n_m = len(idx_all)
    nu_out = ca.SX.zeros(n_m)
    S_out = ca.SX.zeros(n_m, n_m)
    if members:
        rows = [idx_all[j] for j in members]
        My = measurement_scales(spec)
        h_fn = ca.Function("h", [dm.z, dm.p], [dm.h, dm.H])
        hz, Hz = h_fn(zp, dm.p)
        Hm = ca.vertcat(*[Hz[i, :] for i in rows])
        nu = ca.vertcat(*[y[i] * (1.0 / My[i]) - hz[i] for i in rows])
        Rm = ca.diag(ca.vertcat(*[r[i] for i in rows]))
        HP = Hm @ Pp
        S = HP @ Hm.T + Rm
        S = 0.5 * (S + S.T)
        Kt, _, (L, inv) = chol_solve(S, HP)          # K' = S^-1 H P-
        K = Kt.T
        z_new = zp + K @ nu
        IKH = ca.SX.eye(n_x) - K @ Hm
        P_new = congruence(IKH, Pp, K @ Rm @ K.T)
        white = forward_substitution(L, inv, [nu[i] for i in range(nu.shape[0])])
        nis = ca.sumsqr(ca.vertcat(*white))
        for a, j in enumerate(members):
            nu_out[j] = nu[a]
            for b, k in enumerate(members):
                S_out[j, k] = S[a, b]
    else:
        z_new, P_new, nis = zp, Pp, ca.SX(0)
    # clip the bounded states (the augmented parameters) to their physical range
    n_s = len(spec.states)
    z_new = ca.vertcat(z_new[:n_s], ca.fmin(ca.fmax(z_new[n_s:], lo[n_s:]), hi[n_s:]))
    P_sym = P_new          # symmetric by construction (upper triangle mirrored)
    name = f"{spec.name}_{est.name.lower()}_step_m{mask}"
    return ca.Function(name, [dm.z, Pin, dm.w, dm.u, y, dm.p, q, r, lo, hi],
                       [z_new, P_sym, dm.w_next, nu_out, S_out, nis],
                       ["z", "P", "w", "u", "y", "p", "q", "r", "lo", "hi"],
                       ["z_new", "P_new", "w_next", "nu", "S", "nis"])


def measurement_subsets(spec: ModelSpec) -> dict[str, list[str]]:
    """All non-empty measurement subsets (for observability studies beyond the declared bank)."""
    names = [m.name for m in spec.measurements]
    out = {}
    for k in range(1, len(names) + 1):
        for combo in combinations(names, k):
            out["+".join(combo)] = list(combo)
    return out
