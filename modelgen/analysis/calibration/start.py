"""The equation-error start of the output-error fit: the constants minimising the error of the
state equations on the states reconstructed from the measurements (a small bounded
least-squares problem, scipy)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .data import _Prepared
from .model import _Model


def _equation_error(md: _Model, data: list[_Prepared], free: list[int], q0: np.ndarray,
                    lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, str]:
    """Constants minimising the state-equation error on reconstructed states (scaled)."""
    from scipy.optimize import least_squares
    from scipy.signal import savgol_filter
    if not free:
        return q0, "nothing to fit"
    rows = []
    for d in data:
        S = d.S0 * md.scales[:, None]
        if np.any(np.isnan(S[:md.n_phys])):
            return q0, "skipped: not every state can be reconstructed from the measurements"
        win = max(5, int(round(2e-3 / d.h)) | 1)
        dS = savgol_filter(S, win, 3, deriv=1, delta=d.h, axis=1, mode="interp")
        k = slice(win, S.shape[1] - win - 1)
        rows.append((S[:, k], d.U[:, k], dS[:md.n_phys, k]))
    Sx = np.hstack([r[0] for r in rows])
    Ux = np.hstack([r[1] for r in rows])
    dX = np.hstack([r[2] for r in rows])
    stride = max(1, Sx.shape[1] // 1500)
    Sx, Ux, dX = Sx[:, ::stride], Ux[:, ::stride], dX[:, ::stride]
    n = Sx.shape[1]
    w = 1.0 / (np.sqrt(np.mean(dX ** 2, axis=1)) + 1e-30)
    ss, us, xd = ca.SX.sym("s", Sx.shape[0]), ca.SX.sym("u", Ux.shape[0]), ca.SX.sym("d", md.n_phys)
    qs = ca.SX.sym("q", len(free))
    qfull = ca.SX(ca.DM(q0))
    for j, i in enumerate(free):
        qfull[i] = qs[j]
    e = (md.ode(ss, us, ca.DM(md.const_scales) * qfull)[:md.n_phys] - xd) * ca.DM(w)
    one = ca.Function("ee", [ss, us, xd, qs], [e, ca.jacobian(e, qs)])
    many = one.map(n, "thread", 2)

    memo = {}

    def both(x):
        key = x.tobytes()
        if key in memo:
            return memo[key]
        memo.clear()
        r, jac = many(Sx, Ux, dX, x)
        memo[key] = (np.array(r).ravel(order="F"),
                     np.array(jac).reshape(md.n_phys, n, len(free))
                     .transpose(1, 0, 2).reshape(n * md.n_phys, len(free)))
        return memo[key]
    fr = lambda x: both(x)  # noqa: E731
    def fun(x):
        return fr(x)[0]

    def jac(x):
        return fr(x)[1]
    x0 = np.clip(q0[free], lo[free] + 1e-9, hi[free] - 1e-9)
    sol = least_squares(fun, x0, jac=jac, bounds=(lo[free], hi[free]), method="trf",
                        x_scale=1.0, max_nfev=12)
    q = q0.copy()
    q[free] = sol.x
    return q, f"{sol.nfev} evaluations, cost {sol.cost:.4g} -> relative state-equation RMS " \
              f"{math.sqrt(2 * sol.cost / max(len(sol.fun), 1)):.3g}"
