"""The output-error fit by multiple shooting: Gauss-Newton (Bock) on CasADi's exact interval
Jacobians, the node increments condensed onto (initial states, constants), bounded steps by
scipy's ``lsq_linear`` with a line search and a Levenberg-Marquardt fallback (:func:`_fit`); and
the sensitivities of the weighted residuals at its solution (:func:`_sensitivities`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .data import _Prepared
from .model import _Model
from .options import Options
from .refusals import _require_finite


@dataclass
class _Solution:
    q: np.ndarray
    Z: list[np.ndarray]          # node states per recording (n_s, N + 1), scaled
    Yhat: list[np.ndarray]       # (n_y, G) simulated, SI
    iterations: int
    status: str
    seconds: float


def _jac_interval(fn: ca.Function) -> ca.Function:
    """(z, U, q) -> (end, vec Yhat, d end/dz, d end/dq, d vecY/dz, d vecY/dq), all SX."""
    z = ca.SX.sym("z", fn.size1_in(0))
    U = ca.SX.sym("U", fn.size1_in(1), fn.size2_in(1))
    q = ca.SX.sym("q", fn.size1_in(2))
    e, Y = fn(z, U, q)
    y = ca.vec(Y)
    return ca.Function("jf", [z, U, q], [e, y, ca.jacobian(e, z), ca.jacobian(e, q),
                                         ca.jacobian(y, z), ca.jacobian(y, q)])


def _jac_cached(Phi: dict, key) -> ca.Function:
    if ("jac",) + key not in Phi:
        Phi[("jac",) + key] = _jac_interval(Phi[key])
    return Phi[("jac",) + key]


def _evaluate(md: _Model, d: _Prepared, jf: ca.Function, Z: np.ndarray, q: np.ndarray):
    """Interval ends, outputs and Jacobians of one recording at nodes Z, constants q."""
    n_s, n_p, n_y = len(md.names), len(md.const_names), d.Y.shape[0]
    M = d.U.shape[1] // d.N
    e, y, Ez, Eq, Yz, Yq = (np.array(a) for a in jf.map(d.N, "thread", 2)(Z[:, :-1], d.U, q))
    return (e, y.reshape(n_y * M, d.N, order="F").T,
            Ez.reshape(n_s, d.N, n_s).transpose(1, 0, 2),
            Eq.reshape(n_s, d.N, n_p).transpose(1, 0, 2),
            Yz.reshape(n_y * M, d.N, n_s).transpose(1, 0, 2),
            Yq.reshape(n_y * M, d.N, n_p).transpose(1, 0, 2))


def _weights(md: _Model, d: _Prepared) -> np.ndarray:
    M = d.U.shape[1] // d.N
    return np.tile(math.sqrt(d.sub) / md.sigma, M)        # vec order: channel fastest


def _fit(md: _Model, data: list[_Prepared], Phi: dict, q0, lo, hi, opt: Options) -> _Solution:
    """Multiple-shooting Gauss-Newton (Bock): linearise every interval, condense the node
    increments onto (initial states, constants), solve the bounded linear least-squares step
    (scipy ``lsq_linear``), take it with a backtracking line search on the merit
    ``cost + rho * |defects|^2``.  Iterates may be discontinuous; the solution is not."""
    from scipy.optimize import lsq_linear
    t0 = time.perf_counter()
    n_s, n_p = len(md.names), len(md.const_names)
    free = [i for i in range(n_p) if hi[i] > lo[i]]
    R = len(data)
    jfs = [_jac_cached(Phi, (d.U.shape[1] // d.N, d.h, d.sub)) for d in data]
    Zs = [_node_init(md, d, d.U.shape[1] // d.N) for d in data]
    q = np.clip(np.asarray(q0, float), lo, hi)
    ws = [_weights(md, d) for d in data]
    rho = 1e4

    fns = [Phi[(d.U.shape[1] // d.N, d.h, d.sub)].map(d.N, "thread", 2) for d in data]

    def cost_only(Zs, q):
        total = 0.0
        for d, fn, Z, w in zip(data, fns, Zs, ws):
            M = d.U.shape[1] // d.N
            e, Y = (np.array(a) for a in fn(Z[:, :-1], d.U, q))
            y = Y.reshape(d.Y.shape[0], d.N, M).transpose(1, 2, 0).reshape(d.N, M * d.Y.shape[0])
            total += 0.5 * float(np.sum(((_blocks(d, M) - y) * w) ** 2)) \
                + rho * float(np.sum((e - Z[:, 1:]) ** 2))
        return total

    def merit(Zs, q):
        total, evals = 0.0, []
        for d, jf, Z, w in zip(data, jfs, Zs, ws):
            ev = _evaluate(md, d, jf, Z, q)
            M = d.U.shape[1] // d.N
            r = (_blocks(d, M) - ev[1]) * w
            dfx = ev[0] - Z[:, 1:]
            total += 0.5 * float(np.sum(r ** 2)) + rho * float(np.sum(dfx ** 2))
            evals.append((ev, r, dfx))
        return total, evals

    phi, evals = merit(Zs, q)
    _require_finite("cost at the start of the fit", phi)
    it, status = 0, "max_iter"
    for it in range(1, opt.max_iter + 1):  # noqa: B007 (the count is returned)
        rows, rhs, cvecs = [], [], []
        nd = R * n_s + len(free)
        for i, (d, (ev, r, dfx)) in enumerate(zip(data, evals)):
            e, y, Ez, Eq, Yz, Yq = ev
            w = ws[i]
            D = np.zeros((n_s, nd))
            D[:, i * n_s:(i + 1) * n_s] = np.eye(n_s)
            c = np.zeros(n_s)
            A = np.empty((d.N, Yz.shape[1], nd))
            b = np.empty((d.N, Yz.shape[1]))
            cs = np.empty((d.N + 1, n_s))
            cs[0] = c
            Eqf = Eq[:, :, free]
            Yqf = Yq[:, :, free]
            for k in range(d.N):
                A[k] = Yz[k] @ D
                A[k][:, R * n_s:] += Yqf[k]
                b[k] = r[k] - w * (Yz[k] @ c)
                D = Ez[k] @ D
                D[:, R * n_s:] += Eqf[k]
                c = dfx[:, k] + Ez[k] @ c
                cs[k + 1] = c
            rows.append((A * w[None, :, None]).reshape(-1, nd))
            rhs.append(b.reshape(-1))
            cvecs.append(cs)
        A = np.vstack(rows)
        b = np.concatenate(rhs)
        # a recording the model cannot follow overflows the simulation; say so here rather than
        # hand NaN to LAPACK (which prints to stderr and fails to converge)
        _require_finite("Gauss-Newton step (the simulated outputs overflow)", A, b)
        lb = np.full(nd, -np.inf)
        ub = np.full(nd, np.inf)
        lb[R * n_s:] = lo[free] - q[free]
        ub[R * n_s:] = hi[free] - q[free]
        method = "bvls" if nd <= 40 else "trf"
        colnorm = np.linalg.norm(A, axis=0)
        colnorm[colnorm == 0] = 1.0

        def trial(step, alpha):
            newZ = []
            for i, (d, (ev, _r, dfx)) in enumerate(zip(data, evals)):
                Ez, Eq = ev[2], ev[3]
                dz = np.empty((n_s, d.N + 1))
                dz[:, 0] = step[i * n_s:(i + 1) * n_s]
                dq = step[R * n_s:]
                Eqf = Eq[:, :, free]
                for k in range(d.N):   # node increments from the condensed step
                    dz[:, k + 1] = dfx[:, k] + Ez[k] @ dz[:, k] + Eqf[k] @ dq
                newZ.append(Zs[i] + alpha * dz)
            newq = q.copy()
            newq[free] = np.clip(q[free] + alpha * step[R * n_s:], lo[free], hi[free])
            return cost_only(newZ, newq), newZ, newq

        # Gauss-Newton step; if no step length lowers the merit, Levenberg-Marquardt damping
        # (rows sqrt(lambda) * column norms) of growing weight
        accepted, pred0 = False, None
        for lam in (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0):
            if lam == 0.0:
                Al, bl = A, b
            else:
                Al = np.vstack([A, np.diag(math.sqrt(lam) * colnorm)])
                bl = np.concatenate([b, np.zeros(nd)])
            step = lsq_linear(Al, bl, bounds=(lb, ub), method=method, lsmr_tol="auto").x
            if pred0 is None:
                pred0 = 0.5 * float(b @ b) - 0.5 * float(np.sum((b - A @ step) ** 2))
            for alpha in ((1.0, 0.5, 0.25) if lam == 0.0 else (1.0,)):
                phi_new, newZ, newq = trial(step, alpha)
                if phi_new < phi:
                    accepted = True
                    break
            if accepted:
                break
        if not accepted:
            # no step lowers the merit: converged when the Gauss-Newton model itself predicts
            # no material decrease (<= 5 % of the cost: the optimum to the accuracy of the
            # linearisation; measured: fault-free recordings 3e-4 .. 0.02, recordings with a
            # fault 200 .. 260), else a failure
            status = "converged" if pred0 <= 0.05 * phi else "no descent"
            break
        rel = (phi - phi_new) / max(phi, 1e-300)
        Zs, q = newZ, newq
        phi, evals = merit(Zs, q)
        small = float(np.max(np.abs(alpha * step))) if step.size else 0.0
        if rel < 1e-10 or small < 1e-9:
            status = "converged"
            break
    Ys = []
    for d, (ev, _r, _dfx) in zip(data, evals):
        M = d.U.shape[1] // d.N
        Ys.append(ev[1].reshape(d.N, M, d.Y.shape[0]).reshape(d.N * M, d.Y.shape[0]).T)
    return _Solution(q, Zs, Ys, it, status, time.perf_counter() - t0)


def _blocks(d: _Prepared, M: int) -> np.ndarray:
    """Measurement blocks per interval: (N, n_y * M), channel fastest (matches vec Yhat)."""
    n_y = d.Y.shape[0]
    return d.Y[:, :d.N * M].T.reshape(d.N, M * n_y)


def _node_init(md: _Model, d: _Prepared, M: int) -> np.ndarray:
    Z = d.S0[:, ::M][:, :d.N + 1].copy()
    Z[np.isnan(Z)] = 0.0
    return Z


def _sensitivities(md: _Model, data: list[_Prepared], sol: _Solution, Phi: dict):
    """Per recording: weighted residuals (G, n_y) and their Jacobian (G, n_y, n_s + n_p) w.r.t.
    (initial state scaled, every constant scaled), chained through the shooting intervals."""
    n_s, n_p = len(md.names), len(md.const_names)
    out = []
    for d, Z in zip(data, sol.Z):
        M = d.U.shape[1] // d.N
        n_y = d.Y.shape[0]
        jf = _jac_cached(Phi, (M, d.h, d.sub))
        e, y, Ez, Eq, Yz, Yq = _evaluate(md, d, jf, Z, sol.q)
        w = _weights(md, d)
        D = np.hstack([np.eye(n_s), np.zeros((n_s, n_p))])
        Jr = np.empty((d.N, n_y * M, n_s + n_p))
        for k in range(d.N):
            Jr[k] = Yz[k] @ D
            Jr[k][:, n_s:] += Yq[k]
            D = Ez[k] @ D
            D[:, n_s:] += Eq[k]
        Jw = -(Jr * w[None, :, None]).reshape(d.N * M, n_y, n_s + n_p)
        r = ((_blocks(d, M) - y) * w).reshape(d.N * M, n_y)
        out.append((r, Jw))
    return out
