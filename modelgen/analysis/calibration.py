"""Calibration: grey-box identification of a model's constants from fault-free recordings.

Takes arrays (time, inputs, measurements) and a :class:`~modelgen.spec.ModelSpec`; never the
runtime.  The method (justified in ``docs/calibration.md``):

1. **Grid.**  The recording (e.g. 100 kHz) is block-averaged onto a grid of step ``h`` (default
   100 us): inputs are averaged over the block they act on, measurements over the block they
   observe, and the model output is compared with the matching linear interpolation of the
   simulated output, so the averaging costs no bias and divides the sensor noise by sqrt(h/T).
2. **Model.**  The estimator's continuous-time dynamics with every augmented parameter held at its
   nominal constant (``Ksd = Ksd_nom``, ``beta = beta_nom``), integrated by RK4 on the grid.
   The nominals are held unless ``fit`` names them: then they are the unit's healthy baseline,
   fitted like any constant inside ``AugmentedParameter.healthy`` (a fit outside it is refused,
   so a fault is not absorbed into the baseline).
3. **Equation-error start.**  States that are measured, or are the derivative of a measured state,
   are reconstructed with Savitzky-Golay filters; the constants minimising the error of the state
   equations (a small bounded least-squares problem, scipy) start the output-error fit.
4. **Output error, multiple shooting.**  Node states every ``node_s`` (default 1 ms) are free;
   continuity is a constraint; the weighted sum of squared output errors is minimised by
   multiple-shooting Gauss-Newton (Bock): CasADi gives each interval's exact Jacobians, the node
   increments are condensed onto (initial state, constants), and the bounded linear
   least-squares step is scipy's ``lsq_linear`` (line search, Levenberg-Marquardt fallback).
   Every constant is scaled to O(1) and bounded by its declared range.  (IPOPT on the same NLP
   reaches the same optimum, but building it grows quadratically with the intervals: 150 s for
   a 5 s recording against 16 s here.)
5. **What the data identifies.**  The scaled, noise-weighted output sensitivity of every constant
   (the fitted ones, the held ones and the augmented parameters' nominals) is decomposed by SVD:
   near-null directions are the symmetries (``{beta_nom, Vo}``: only ``beta/Vo`` is seen).  A
   constant asked whose direction the data does not resolve (std > 5 % of its scale with the
   others fitted), or whose Fisher 95 % interval is wider than 20 % of its declared range,
   refuses the recording, naming it: too weakly excited for the constants asked.
6. **Honest uncertainty.**  The residuals at 100 kHz are strongly autocorrelated (model error and
   the closed loop), so the Gauss-Newton covariance is replaced by the sandwich
   ``B^-1 Omega B^-1`` with ``Omega`` the Newey-West (Bartlett) long-run covariance of the score
   contributions, bandwidth by Andrews' AR(1) plug-in rule; intervals are +-1.96 std.
7. **Checks.**  Fit % per channel (``100 (1 - |y - y_hat| / |y - mean y|)``) and the coloured part
   of the residual relative to the sensor noise, on the fit and the validation recordings; a poor
   fit or coloured residuals is a warning (a fault in the recording must not become the nominal).
   A constant outside, at, or with its interval reaching the edge of its declared plausibility
   range is refused (the unit may already be faulty, or a channel is mislabelled), as is any
   breakdown of the numerics (LinAlgError, non-finite values): :class:`CalibrationRefused`,
   one line naming the recording and the fix.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import ModelSpecError
from ..spec import ModelSpec, Symbols


class CalibrationRefused(ModelSpecError):
    """The data cannot calibrate what was asked (too short, not excited, unknown constant)."""


@dataclass(frozen=True)
class Data:
    """One recording as arrays: ``t`` (n,) s, ``u`` (n, n_u) inputs, ``y`` (n, n_y) measurements,
    in the spec's order and SI units; ``name`` and ``sha256`` identify it in the report."""

    name: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    sha256: str = ""


@dataclass(frozen=True)
class Options:
    """Numerical choices (defaults justified in docs/calibration.md)."""

    grid_s: float = 1e-4          # RK4 step and comparison grid
    node_s: float = 1e-3          # multiple-shooting node spacing
    min_duration_s: float = 0.1   # shorter recordings are refused
    max_scaled_std: float = 0.05  # a constant is identified when its std <= this x its scale
    max_condition: float = 1e4    # condition number of the fitted sensitivity columns
    min_fit_pct: float = 98.0     # fit % (sensor noise removed) below which the fit is poor
    max_colour: float = 3.0       # coloured residual RMS / white residual RMS above which it warns
    max_iter: int = 200
    excitation_factor: float = 5.0   # input std must exceed this x its sensor noise
    nw_min_lag_s: float = 0.005   # Newey-West bandwidth at least this long (the plant's memory)
    max_interval_of_range: float = 0.2  # Fisher 95 % interval of a constant / its declared range
    edge_of_range: float = 1e-3   # a constant this close to a bound (x the range) sits at it


@dataclass
class _Prepared:
    name: str
    U: np.ndarray        # (n_u, G) block-mean inputs on the grid
    Y: np.ndarray        # (n_y, G) block-mean measurements, block j observing (t_j, t_j+1]
    S0: np.ndarray       # (n_s, G + 1) reconstructed states on the grid (scaled), NaN unknown
    N: int               # shooting intervals
    h: float
    sub: int
    t0: float
    sha256: str


# -- the model as CasADi functions ----------------------------------------------------------------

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


# -- data preparation -----------------------------------------------------------------------------

def _block_mean(a: np.ndarray, sub: int, G: int, offset: int = 0) -> np.ndarray:
    return a[offset:offset + G * sub].reshape(G, sub, -1).mean(axis=1)


def _check_data(spec: ModelSpec, d: Data, opt: Options) -> float:
    n_u, n_y = len(spec.inputs), len(spec.measurements)
    t, u, y = np.asarray(d.t, float), np.asarray(d.u, float), np.asarray(d.y, float)
    if u.ndim != 2 or u.shape[1] != n_u or y.ndim != 2 or y.shape[1] != n_y or \
            not (len(t) == len(u) == len(y)):
        raise CalibrationRefused(f"{d.name}: expected t (n,), inputs (n, {n_u}) and measurements "
                                 f"(n, {n_y}); got {t.shape}, {u.shape}, {y.shape}")
    if len(t) < 3:
        raise CalibrationRefused(f"{d.name}: {len(t)} samples; record at least "
                                 f"{opt.min_duration_s} s")
    dt = float(np.median(np.diff(t)))
    duration = t[-1] - t[0]
    if duration < opt.min_duration_s * (1 - 1e-9):
        raise CalibrationRefused(
            f"{d.name}: the recording is {duration:.4g} s long; calibration needs at least "
            f"{opt.min_duration_s} s of fault-free motion (record longer, e.g. a study with "
            "duration_s = 0.5)")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise CalibrationRefused(f"{d.name}: non-finite values; calibration needs a complete "
                                 "recording (cut the gap out or record again)")
    for i, q in enumerate(spec.inputs):
        noise = getattr(q, "noise_std", 0.0) or 0.0
        spread = float(np.std(u[:, i]))
        if spread <= opt.excitation_factor * max(noise, 1e-12 * q.scale):
            raise CalibrationRefused(
                f"{d.name}: input {q.name} barely moves (std {spread:.3g} {q.unit}, sensor noise "
                f"{noise:.3g} {q.unit}): the recording does not excite the actuator. Record a "
                "moving command, e.g. a study with [command] offset_deg = 0.3, amplitude_deg = "
                "1.0, omega_rad_s = 25 for 0.5 s or more")
    return dt


def _prepare(md: _Model, d: Data, opt: Options) -> _Prepared:
    dt = _check_data(md.spec, d, opt)
    sub = max(1, int(round(opt.grid_s / dt)))
    h = sub * dt
    M = max(1, int(round(opt.node_s / h)))
    n = len(d.t)
    G = ((n - 1) // sub) // M * M
    N = G // M
    U = _block_mean(np.asarray(d.u, float), sub, G).T
    Y = _block_mean(np.asarray(d.y, float), sub, G, offset=1).T
    S0 = _reconstruct(md, d, sub, G, h, U)
    return _Prepared(d.name, U, Y, S0, N, h, sub, float(d.t[0]), d.sha256)


def _reconstruct(md: _Model, d: Data, sub: int, G: int, h: float, U: np.ndarray) -> np.ndarray:
    """Grid-point states (scaled) from the measurements where the structure allows; else NaN.

    A state is reconstructed when a measurement is that state (Savitzky-Golay smoothing over
    about 2 ms); a state that is the derivative of a reconstructed one (``d x / dt = v``) by the
    Savitzky-Golay derivative; input states by simulating their input-driven dynamics with the
    nominal constants.
    """
    from scipy.signal import savgol_filter
    n_s = len(md.names)
    y = np.asarray(d.y, float)
    dt = h / sub
    win = max(7, int(round(2e-3 / dt)) | 1)
    win = min(win, (len(y) - 1) | 1 if len(y) % 2 == 0 else len(y))
    idx = np.arange(G + 1) * sub
    X = np.full((n_s, G + 1), np.nan)
    p0 = np.array([c.value for c in md.spec.constants])
    rng = np.random.default_rng(0)
    probes = [md.scales * rng.standard_normal(n_s) for _ in range(3)]
    a = ca.SX.sym("a", n_s)
    u0 = ca.DM.zeros(len(md.spec.inputs))
    jac_out = ca.Function("jo", [a], [ca.jacobian(md.out(a, p0), a)])
    jac_ode = ca.Function("jd", [a], [ca.jacobian(md.ode(a, u0, p0), a)])
    Jo = [np.array(jac_out(pr)) for pr in probes]
    Jd = [np.array(jac_ode(pr)) for pr in probes]
    for j, _ in enumerate(md.spec.measurements):
        i = _unit_row([J[j] for J in Jo])
        if i is not None and np.all(np.isnan(X[i])):
            X[i] = savgol_filter(y[:, j], win, 3, mode="interp")[idx]
            k = _unit_row([J[i] for J in Jd]) if i < md.n_phys else None
            if k is not None and k != i and k < md.n_phys and np.all(np.isnan(X[k])):
                # d s_i / dt = s_k exactly -> s_k is the derivative of the measured s_i
                X[k] = savgol_filter(y[:, j], win, 3, deriv=1, delta=dt, mode="interp")[idx]
    if md.n_phys < n_s:               # input states: simulate with nominal constants
        X[md.n_phys:] = _input_states(md, U, h, p0)
    return X / md.scales[:, None]


def _input_states(md: _Model, U: np.ndarray, h: float, p: np.ndarray) -> np.ndarray:
    """Input states on the grid (n_w, G + 1) from zero, RK4 with the inputs held per block.

    Valid because input dynamics depend on inputs, input states and constants only."""
    n_w = len(md.names) - md.n_phys
    w = ca.SX.sym("w", n_w)
    u = ca.SX.sym("u", U.shape[0])
    f = lambda a: md.ode(ca.vertcat(ca.DM.zeros(md.n_phys), a), u, p)[md.n_phys:]  # noqa: E731
    k1 = f(w)
    k2 = f(w + h / 2 * k1)
    k3 = f(w + h / 2 * k2)
    k4 = f(w + h * k3)
    step = ca.Function("w_step", [w, u], [w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    W = np.array(step.mapaccum(U.shape[1])(np.zeros(n_w), U))
    return np.hstack([np.zeros((n_w, 1)), W])


def _unit_row(rows) -> int | None:
    """The index i when every row is the unit vector e_i (the expression is that state)."""
    if not all(np.allclose(r, rows[0]) for r in rows):
        return None
    nz = np.flatnonzero(np.abs(rows[0]) > 0)
    if len(nz) == 1 and np.isclose(rows[0][nz[0]], 1.0):
        return int(nz[0])
    return None


# -- equation-error start -------------------------------------------------------------------------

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


# -- output-error fit by multiple shooting --------------------------------------------------------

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


# -- sensitivities, covariance, identifiability ---------------------------------------------------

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


def _bartlett_bandwidth(g: np.ndarray, minimum: int = 1) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth for the Bartlett kernel, at least ``minimum``."""
    n = g.shape[0]
    num = den = 0.0
    for a in range(g.shape[1]):
        x = g[:, a]
        if not np.any(x):
            continue
        rho = float(np.dot(x[1:], x[:-1]) / max(np.dot(x[:-1], x[:-1]), 1e-300))
        rho = min(max(rho, -0.999), 0.999)
        s2 = float(np.var(x[1:] - rho * x[:-1]))
        num += 4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2**2 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    return int(min(max(minimum, math.ceil(1.1447 * (alpha * n) ** (1 / 3))), n // 4))


def _long_run(g: np.ndarray, L: int) -> np.ndarray:
    """Newey-West long-run covariance sum_{|l| < L} (1 - |l|/L) Gamma_l, via FFT."""
    n, k = g.shape
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    Fg = np.fft.rfft(g, nfft, axis=0)
    cross = np.fft.irfft(Fg[:, :, None].conj() * Fg[:, None, :], nfft, axis=0)  # (lag, a, b)
    lags = np.arange(L)
    w = 1 - lags / L
    gam = cross[:L]                                  # Gamma_l[a, b] = sum_t g[t, a] g[t+l, b]
    omega = w[0] * gam[0]
    omega = omega + np.einsum("l,lab->ab", w[1:], gam[1:] + gam[1:].transpose(0, 2, 1))
    return 0.5 * (omega + omega.T)


def _svd_report(md: _Model, Jall: np.ndarray, names: list[str]) -> dict:
    """What the data cannot separate, over every constant (fitted, held, nominals).

    Columns are sensitivities to relative changes (``q = value / scale``), so a null direction
    is the vector of exponents of an unseen product: ``(beta_nom +1, Vo +1)`` means only
    ``beta_nom / Vo`` is seen.  Reported: directions of the SVD with relative singular value
    below 1e-3, and pairs of constants whose sensitivity columns are parallel to 0.995 or
    better (a pair the recording sees only as a ratio or product, e.g. beta_nom and Vo: the
    two-chamber stiffening separates them only weakly).
    """
    norms = np.linalg.norm(Jall, axis=0)
    keep = norms > 1e-12 * max(norms.max(), 1e-300)
    kept = [n for n, k in zip(names, keep) if k]
    J = Jall[:, keep]
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    dirs = []
    for sval, v in zip(sv, Vt):
        if sval / sv[0] < 1e-3:
            v = v / np.max(np.abs(v))
            big = {kept[i]: float(v[i]) for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.05}
            dirs.append({"sigma_rel": float(sval / sv[0]), "direction": big})
    Jn = J / norms[keep]
    cos = Jn.T @ Jn
    pairs = []
    for i in range(len(kept)):
        for j in range(i + 1, len(kept)):
            if abs(cos[i, j]) >= 0.995:
                ratio = -float(J[:, i] @ J[:, j]) / float(J[:, j] @ J[:, j])
                pairs.append({"constants": [kept[i], kept[j]], "cosine": float(cos[i, j]),
                              "direction": {kept[i]: 1.0, kept[j]: ratio}})
    partners = {}
    for nom in [q.nominal for q in md.spec.parameters]:
        if nom not in kept:
            continue
        i = kept.index(nom)
        c = np.abs(cos[i]).copy()
        c[i] = 0
        j = int(np.argmax(c))
        ratio = -float(J[:, i] @ J[:, j]) / float(J[:, j] @ J[:, j])
        partners[nom] = {"constants": [nom, kept[j]], "cosine": float(cos[i, j]),
                         "direction": {nom: 1.0, kept[j]: ratio}}
    return {"constants": kept, "unseen": [n for n, k in zip(names, keep) if not k],
            "singular_values_rel": [float(x / sv[0]) for x in sv], "near_null": dirs,
            "parallel_pairs": pairs, "nominal_partners": partners}


def _select(md: _Model, sens, candidates: list[int], opt: Options):
    """Drop, one by one, the candidate with the largest scaled std until the rest is resolved."""
    n_s = len(md.names)
    free = list(candidates)
    held = []
    while free:
        nrec = len(sens)
        blocks = []
        for i, (_r, Jw) in enumerate(sens):
            Ji = Jw.reshape(-1, Jw.shape[2])
            B = np.zeros((Ji.shape[0], nrec * n_s + len(free)))
            B[:, i * n_s:(i + 1) * n_s] = Ji[:, :n_s]
            B[:, nrec * n_s:] = Ji[:, [n_s + f for f in free]]
            blocks.append(B)
        J = np.vstack(blocks)
        norms = np.linalg.norm(J, axis=0)
        norms[norms == 0] = 1.0
        Jn = J / norms
        sv = np.linalg.svd(Jn, compute_uv=False)
        cond = float(sv[0] / max(sv[-1], 1e-300))
        s2 = float(np.mean(np.concatenate([r.ravel() for r, _ in sens]) ** 2))
        try:
            cov = np.linalg.inv(J.T @ J) * s2
            std = np.sqrt(np.maximum(np.diag(cov)[nrec * n_s:], 0))
        except np.linalg.LinAlgError:
            std = np.full(len(free), np.inf)
        worst = int(np.argmax(std))
        if std[worst] <= opt.max_scaled_std and cond <= opt.max_condition:
            break
        name = md.const_names[free[worst]]
        held.append({"name": name, "scaled_std": float(std[worst]),
                     "condition": cond, "limit": opt.max_scaled_std,
                     "why": (f"not resolved by this recording: its std would be "
                             f"{std[worst]:.3g} x its scale (limit {opt.max_scaled_std}) with the "
                             f"others fitted (condition number {cond:.3g})")})
        free.pop(worst)
    return free, held


def _bounds(spec: ModelSpec) -> dict[str, tuple[float, float]]:
    """The range each constant may be fitted in (SI): its declared ``calibrate`` range, and for
    an augmented parameter's nominal its healthy range (:meth:`ModelSpec.baseline_bounds`)."""
    out = {c.name: tuple(c.calibrate) for c in spec.constants if c.calibrate is not None}
    out.update(spec.baseline_bounds())
    return out


def _range_text(c, spec: ModelSpec | None = None) -> str:
    lo, hi = c.calibrate if c.calibrate is not None else spec.baseline_bounds()[c.name]
    return f"[{lo:.4g}, {hi:.4g}] {c.unit}"


def _refuse_implausible(spec: ModelSpec, md: _Model, where: str, q: np.ndarray, idx: list[int],
                        std: dict, opt: Options) -> None:
    """Refuse a fit that puts a constant outside, at, or (its 95 % interval reaching) the edge
    of its declared plausibility range.

    A healthy unit of the model's type has its constants inside the declared ranges; a fit that
    needs one at a bound is explained by a fault already present (half the bulk modulus makes
    Vo twice its value) or by a recording that is not of this model's channels.
    """
    cons = {c.name: c for c in spec.constants}
    base = {q.nominal: q.name for q in spec.parameters}
    bad = []
    for i in idx:
        name = md.const_names[i]
        c = cons[name]
        lo, hi = _bounds(spec)[name]
        v = float(q[i] * md.const_scales[i])
        margin = max(opt.edge_of_range * (hi - lo), 1.96 * std.get(name, 0.0))
        if not (lo + margin < v < hi - margin):
            side = "lower" if v - lo <= hi - v else "upper"
            txt = f"{name} = {v:.4g} {c.unit}"
            if name in std:
                txt += f" +- {1.96 * std[name]:.2g} (95 %)"
            what = f" (the healthy baseline of {base[name]})" if name in base else ""
            bad.append(f"{txt}{what} at the {side} edge of its plausibility range "
                       f"{_range_text(c, spec)}")
    if bad:
        raise CalibrationRefused(
            f"{where}: the fit puts {'; '.join(bad)}: the unit may already be faulty, or a "
            "channel is mislabelled (swapped, sign-flipped or in other units). Check the "
            "recording's columns and the unit; calibrate on a fault-free recording of a healthy "
            "unit")


def _too_wide(spec: ModelSpec, fitted: dict, opt: Options) -> list[dict]:
    """Fitted constants the recording's information does not narrow: the 95 % interval from
    the Fisher information (the Gauss-Newton std, ``sigma^2 (J^T J)^-1`` with the nuisance
    initial states) wider than ``max_interval_of_range`` of the declared range.

    The Fisher std measures excitation; the reported (sandwich) std also carries the model's
    misfit, which the fit-% and colour checks judge.
    """
    out = []
    for name, f in fitted.items():
        lo, hi = f["bounds"]
        frac = 2 * 1.96 * f["std_gauss_newton"] / (hi - lo)
        if not frac <= opt.max_interval_of_range:
            out.append({"name": name, "interval_of_range": frac, "scaled_std": None,
                        "std": f["std_gauss_newton"]})
    return out


def _refuse_undetermined(spec: ModelSpec, md: _Model, where: str, undetermined: list[dict],
                         asked: bool) -> None:
    """Refuse a recording too weakly excited for the constants asked, naming each constant it
    does not determine (its std and 95 % interval against its value and its range)."""
    cons = {c.name: c for c in spec.constants}
    parts = []
    for h in undetermined:
        c = cons[h["name"]]
        lo, hi = _bounds(spec)[c.name]
        if h.get("scaled_std") is not None:
            sd = h["scaled_std"] * md.const_scales[md.const_names.index(c.name)]
            rel = f"std {100 * h['scaled_std']:.3g} % of its scale, limit " \
                  f"{100 * h['limit']:.3g} %"
        else:
            sd = h["std"]
            rel = (f"95 % interval {100 * h['interval_of_range']:.3g} % of its range "
                   f"{_range_text(c, spec)}, limit {100 * h['limit']:.3g} %")
        parts.append(f"{c.name} (std {sd:.2g} {c.unit}: {rel})")
    names = ", ".join(h["name"] for h in undetermined)
    drop = ("drop them from --fit" if asked else
            f"fit only what it determines with --fit (without {names})")
    raise CalibrationRefused(
        f"{where}: the recording is too weakly excited to determine {'; '.join(parts)}. Record "
        "a step or a sine that moves the actuator (e.g. a study with [command] offset_deg = "
        "0.3, amplitude_deg = 1.0, omega_rad_s = 25 for 0.5 s or more, keeping the start-up "
        f"step), or {drop}")


@dataclass
class Result:
    """Everything the report, constants.toml and the CLI need (SI)."""

    model: str
    fitted: dict                 # name -> {value, std, interval, nominal, unit, ...}
    held: dict                   # name -> {value, why}
    correlation: dict
    symmetries: list
    fit_pct: dict                # recording -> {measurement: pct}
    colour: dict                 # recording -> {measurement: coloured/white}
    warnings: list
    method: dict
    recordings: list
    validation: list
    traces: dict = field(default_factory=dict)   # recording -> arrays for the figure
    seconds: float = 0.0

    def as_json(self) -> dict:
        """The result as JSON-ready data (without the figure's traces)."""
        d = {k: v for k, v in self.__dict__.items() if k != "traces"}
        return d


def _channel_stats(md, d: _Prepared, Yhat: np.ndarray) -> tuple[dict, dict, dict, dict]:
    """Per measurement: fit %, colour (residual RMS / its white part) and stationarity (the
    largest over the smallest residual RMS of five equal windows: a fault in the recording
    makes the best compromise fit one part of it and miss the other)."""
    fit, colour, station, model_fit = {}, {}, {}, {}
    for j, m in enumerate(md.spec.measurements):
        y, e = d.Y[j], d.Y[j] - Yhat[j]
        den = np.linalg.norm(y - y.mean())
        fit[m.name] = float(100 * (1 - np.linalg.norm(e) / den)) if den > 0 else float("nan")
        # the same with the declared sensor noise's share of the residual removed: what the
        # model misses, independent of the sample rate and the noise level
        noise2 = len(e) * (md.sigma[j] ** 2 / d.sub)
        miss = math.sqrt(max(float(e @ e) - noise2, 0.0))
        model_fit[m.name] = float(100 * (1 - miss / den)) if den > 0 else float("nan")
        white = math.sqrt(max(np.var(np.diff(e)) / 2, 1e-300))
        colour[m.name] = float(np.std(e) / white)
        w = [float(np.sqrt(np.mean(c ** 2))) for c in np.array_split(e, 5)]
        station[m.name] = max(w) / max(min(w), 1e-300)
    return fit, colour, station, model_fit


def calibrate(spec: ModelSpec, recordings: list[Data], fit: list[str] | None = None,
              validation: list[Data] = (), options: Options | None = None) -> Result:
    """Fit the calibratable constants of ``spec`` to fault-free recordings; see the module doc."""
    t_start = time.perf_counter()
    opt = options or Options()
    md = _model(spec)
    if not recordings:
        raise CalibrationRefused("give at least one fault-free recording")
    calib = [c.name for c in spec.calibratable()]
    held_fixed = {q.nominal for q in spec.parameters}
    if fit:
        for name in fit:
            if name not in md.const_names:
                raise CalibrationRefused(
                    f"--fit: model {spec.name!r} has no constant {name!r}; calibratable: "
                    f"{', '.join(calib) or 'none'}")
            if name in held_fixed:
                continue          # the unit's healthy baseline, inside AugmentedParameter.healthy
            if name not in calib:
                raise CalibrationRefused(
                    f"--fit: {name!r} is not declared calibratable in model {spec.name!r} "
                    f"(calibratable: {', '.join(calib)}); declare Constant(..., calibrate=(lo, hi))")
        candidates = list(dict.fromkeys(fit))
    else:
        candidates = calib
    if not candidates:
        raise CalibrationRefused(f"model {spec.name!r} declares no calibratable constant")
    prep = [_prepare(md, d, opt) for d in recordings]
    vprep = [_prepare(md, d, opt) for d in validation]
    where = ", ".join(d.name for d in prep)
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return _calibrate_prepared(spec, md, prep, vprep, fit, candidates, opt, recordings,
                                       validation, t_start)
    except CalibrationRefused:
        raise
    except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
        # the numerics broke down (an SVD that does not converge, a singular matrix, NaN in a
        # bounded least-squares step): the model cannot follow this recording at all
        what = str(exc) if isinstance(exc, _Breakdown) else f"{type(exc).__name__}: {exc}"
        raise CalibrationRefused(_breakdown_text(spec, where, what)) from None


def _breakdown_text(spec: ModelSpec, where: str, what: str) -> str:
    """The one-line refusal when the fit's numerics fail: what failed, and what to check."""
    chans = ", ".join(f"{q.name} [{q.unit}]" for q in list(spec.inputs) + list(spec.measurements))
    what = " ".join(str(what).split())
    return (f"{where}: the fit broke down ({what}): the model cannot follow this recording. "
            f"Check that its columns are the model's ({chans}, SI units), none swapped, "
            "sign-flipped or scaled (e.g. mm for m), and that it is a fault-free run of the "
            "actuator; then calibrate again")


class _Breakdown(FloatingPointError):
    """Non-finite values inside the fit (raised internally, refused by :func:`calibrate`)."""


def _require_finite(what: str, *arrays) -> None:
    for a in arrays:
        if not np.all(np.isfinite(np.asarray(a, float))):
            raise _Breakdown(f"non-finite {what}")


def _calibrate_prepared(spec, md, prep, vprep, fit, candidates, opt, recordings, validation,
                        t_start) -> Result:
    """The numerics of :func:`calibrate` on prepared recordings; the refusal rules of
    docs/calibration.md applied to the fit's own results."""
    Phi = {}
    for d in prep + vprep:
        M = d.U.shape[1] // d.N
        Phi.setdefault((M, d.h, d.sub), _interval(md, M, d.h, d.sub))
    nominal = np.array([c.value for c in spec.constants]) / md.const_scales
    bounds = _bounds(spec)
    where = ", ".join(d.name for d in prep)

    def box(free_idx):
        lo, hi = nominal.copy(), nominal.copy()
        for i in free_idx:
            b = bounds[md.const_names[i]]
            lo[i], hi[i] = b[0] / md.const_scales[i], b[1] / md.const_scales[i]
        return lo, hi

    cand_idx = [md.const_names.index(n) for n in candidates]
    lo, hi = box(cand_idx)
    q_ee, ee_note = _equation_error(md, prep, cand_idx, nominal, lo, hi)
    sol = _fit(md, prep, Phi, q_ee, lo, hi, opt)
    if sol.status != "converged":
        # a second start: the datasheet's constants.  The equation-error start can land where
        # the output-error cost has no descent direction the bounded Gauss-Newton step finds
        # (seen on fleet units with a second-order valve model: no descent after 1 iteration);
        # the recording's own checks below still decide whether the fit is accepted.
        retry = _fit(md, prep, Phi, np.clip(nominal, lo, hi), lo, hi, opt)
        if retry.status == "converged":
            ee_note += (f"; the fit from it stopped ({sol.status} after {sol.iterations} "
                        "iterations), restarted from the nominal constants")
            sol = retry
    _require_finite("constants or simulated outputs", sol.q, *sol.Yhat)
    # rule 1, plausibility: a constant the fit pins at its declared bound
    _refuse_implausible(spec, md, where, sol.q, cand_idx, {}, opt)
    sens = _sensitivities(md, prep, sol, Phi)
    _require_finite("sensitivities", *[a for rs in sens for a in rs])
    free, held_info = _select(md, sens, cand_idx, opt)
    # rule 2, identification: every constant asked must be determined by the recording
    if held_info:
        _refuse_undetermined(spec, md, where, held_info, bool(fit))
    res = _assemble(spec, md, prep, vprep, Phi, sol, sens, free, held_info, opt, ee_note,
                    nominal, recordings, validation, t_start)
    _require_finite("standard deviations", *[(f["std"], f["std_gauss_newton"])
                                              for f in res.fitted.values()])
    # the same two rules on the reported (honest) intervals
    _refuse_implausible(spec, md, where, sol.q, free,
                        {n: f["std"] for n, f in res.fitted.items()}, opt)
    wide = [dict(w, limit=opt.max_interval_of_range) for w in _too_wide(spec, res.fitted, opt)]
    if wide:
        _refuse_undetermined(spec, md, where, wide, bool(fit))
    return res


def _assemble(spec, md, prep, vprep, Phi, sol, sens, free, held_info, opt, ee_note, nominal,
              recordings, validation, t_start) -> Result:
    n_s = len(md.names)
    nrec = len(prep)
    # covariance: sandwich with Newey-West meat, per recording, nuisance initial states included
    k = nrec * n_s + len(free)
    B = np.zeros((k, k))
    Om = np.zeros((k, k))
    Lmax = 0
    for i, (r, Jw) in enumerate(sens):
        G = Jw.shape[0]
        Jb = np.zeros((G, Jw.shape[1], k))
        Jb[:, :, i * n_s:(i + 1) * n_s] = Jw[:, :, :n_s]
        Jb[:, :, nrec * n_s:] = Jw[:, :, [n_s + f for f in free]]
        B += np.einsum("tca,tcb->ab", Jb, Jb)
        g = np.einsum("tca,tc->ta", Jb, r)
        L = _bartlett_bandwidth(g[:, nrec * n_s:],
                                max(1, int(round(opt.nw_min_lag_s / prep[i].h))))
        Lmax = max(Lmax, L)
        Om += _long_run(g, L)
    Binv = np.linalg.inv(B)
    cov_nw = Binv @ Om @ Binv
    s2 = float(np.mean(np.concatenate([r.ravel() for r, _ in sens]) ** 2))
    cov_gn = Binv * s2
    sl = slice(nrec * n_s, k)
    # The sandwich at the optimum is biased low in short records (the scores sum to zero), so
    # no std is allowed below its Gauss-Newton value: C = D C_nw D, D = max(1, std_gn / std_nw).
    C = cov_nw[sl, sl]
    std_gn = np.sqrt(np.maximum(np.diag(cov_gn[sl, sl]), 0))
    std_nw = np.sqrt(np.maximum(np.diag(C), 0))
    Dm = np.maximum(1.0, std_gn / np.maximum(std_nw, 1e-300))
    C = C * np.outer(Dm, Dm)
    std_s = np.sqrt(np.maximum(np.diag(C), 0))
    corr = C / np.outer(std_s, std_s)
    fitted = {}
    cons = {c.name: c for c in spec.constants}
    for j, i in enumerate(free):
        name = md.const_names[i]
        sc = md.const_scales[i]
        v, s = float(sol.q[i] * sc), float(std_s[j] * sc)
        lo_b, hi_b = _bounds(spec)[name]
        at_bound = bool(min(v - lo_b, hi_b - v) <= 1e-6 * max(abs(sc), 1e-300))
        fitted[name] = {"value": v, "std": s, "interval95": [v - 1.96 * s, v + 1.96 * s],
                        "nominal": cons[name].value, "unit": cons[name].unit,
                        "change_rel": (v / cons[name].value - 1) if cons[name].value else None,
                        "std_gauss_newton": float(std_gn[j] * sc),
                        "inflation": float(std_s[j] / std_gn[j]) if std_gn[j] > 0 else None,
                        "at_bound": at_bound, "bounds": [lo_b, hi_b]}
    held = {}
    for c in spec.constants:
        if c.name in fitted:
            continue
        why = "declared held (no calibrate bounds)"
        if c.name in {q.nominal for q in spec.parameters}:
            why = ("nominal of an augmented parameter: held at the datasheet value (fit the "
                   f"unit's healthy baseline with --fit {c.name})")
        for h in held_info:
            if h["name"] == c.name:
                why = h["why"]
        held[c.name] = {"value": c.value, "unit": c.unit, "why": why}
    # symmetries over every constant the model has
    Jall = np.vstack([Jw[:, :, n_s:].reshape(-1, Jw.shape[2] - n_s) for _, Jw in sens])
    svd = _svd_report(md, Jall, md.const_names)
    symmetries = []
    pairs = list(svd["parallel_pairs"])
    for pr in svd["nominal_partners"].values():
        if abs(pr["cosine"]) >= 0.95 and \
                set(pr["constants"]) not in [set(q["constants"]) for q in pairs]:
            pairs.append(pr)
    for pr in pairs:
        a, b = pr["constants"]
        direction = {k: round(v, 2) for k, v in pr["direction"].items()}
        symmetries.append({"constants": [a, b], "cosine": pr["cosine"], "direction": direction,
                           "meaning": _symmetry_text(spec, direction, fitted)})
    for dct in svd["near_null"]:
        direction = {k: round(v, 2) for k, v in dct["direction"].items() if abs(v) >= 0.05}
        symmetries.append({"constants": sorted(direction), "sigma_rel": dct["sigma_rel"],
                           "direction": direction,
                           "meaning": _symmetry_text(spec, direction, fitted)})
    fit_pct, colour, station, model_fit, traces, warnings = {}, {}, {}, {}, {}, []
    for d, Y in zip(prep, sol.Yhat):
        fit_pct[d.name], colour[d.name], station[d.name], model_fit[d.name] = \
            _channel_stats(md, d, Y)
        traces[d.name] = _trace(md, d, Y, "fit")
    vals = []
    for d in vprep:
        qv = sol.q
        vsol = _fit(md, [d], Phi, qv, qv, qv, opt)
        fit_pct[d.name], colour[d.name], station[d.name], model_fit[d.name] = \
            _channel_stats(md, d, vsol.Yhat[0])
        traces[d.name] = _trace(md, d, vsol.Yhat[0], "validation")
        vals.append(d.name)
    for rec, f in fit_pct.items():
        for ch, pct in model_fit[rec].items():
            if not pct >= opt.min_fit_pct:
                warnings.append(f"{rec}: fit of {ch} without the sensor noise is {pct:.1f} % "
                                f"(< {opt.min_fit_pct} %; with it {f[ch]:.1f} %): the "
                                "model does not explain this recording -- a fault in it, or an "
                                "unmodelled effect; do not use these constants as the nominal")
        for ch, c in colour[rec].items():
            if not c <= opt.max_colour:
                warnings.append(f"{rec}: the {ch} residual is not white (coloured/white RMS "
                                f"{c:.2f} > {opt.max_colour}): systematic misfit -- a fault in "
                                "the recording, or an effect the model lacks")
    if sol.status != "converged":
        warnings.append(f"{', '.join(d.name for d in prep)}: the fit did not converge "
                        f"({sol.status} after {sol.iterations} "
                        "iterations): no model of this structure explains the recording -- a "
                        "fault in it, or an effect the model lacks")
    method = {"stationarity": station, "fit_without_noise_pct": model_fit,
              "kind": "output error; multiple-shooting Gauss-Newton (Bock) on CasADi "
                      "sensitivities, bounded steps by scipy lsq_linear, Levenberg-Marquardt "
                      "fallback; equation-error start",
              "grid_s": prep[0].h, "samples_per_grid_step": prep[0].sub,
              "node_s": prep[0].h * (prep[0].U.shape[1] // prep[0].N),
              "intervals": [d.N for d in prep], "iterations": sol.iterations,
              "status": sol.status, "solve_s": round(sol.seconds, 3),
              "equation_error": ee_note, "newey_west_bandwidth_grid_steps": Lmax,
              "candidates": [md.const_names[i] for i in sorted(set(free) | {
                  md.const_names.index(h["name"]) for h in held_info})],
              "svd": svd}
    recs = [{"name": d.name, "sha256": d.sha256, "samples": len(d.t),
             "duration_s": float(d.t[-1] - d.t[0])} for d in recordings]
    vrecs = [{"name": d.name, "sha256": d.sha256, "samples": len(d.t),
              "duration_s": float(d.t[-1] - d.t[0])} for d in validation]
    names = list(fitted)
    return Result(spec.name, fitted, held,
                  {"names": names, "matrix": [[float(x) for x in row] for row in corr]},
                  symmetries, fit_pct, colour, warnings, method, recs, vrecs, traces,
                  time.perf_counter() - t_start)


def _trace(md, d: _Prepared, Yhat, role) -> dict:
    t = d.t0 + (np.arange(d.Y.shape[1]) + 0.5) * d.h
    return {"t": t, "y": d.Y, "yhat": Yhat, "names": [m.name for m in md.spec.measurements],
            "role": role}


def _symmetry_text(spec: ModelSpec, direction: dict, fitted: dict) -> str:
    """Plain words for an unseen direction (exponents of relative changes)."""
    names = sorted(direction, key=lambda n: -abs(direction[n]))
    if len(names) == 2:
        a, b = names
        r = direction[a] / direction[b]       # invariant: a / b^r
        seen = f"{a} / {b}" if abs(r - 1) < 0.05 else f"{a} / {b}^{r:.3g}"
        seen = f"only {seen} is seen"
    elif len(names) == 1:
        seen = f"{names[0]} is not seen"
    else:
        seen = ("moving them together along these relative changes leaves the outputs "
                "unchanged; only combinations invariant under it are seen")
    nominals = {q.nominal: q.name for q in spec.parameters}
    held = [n for n in names if n not in fitted]
    moved = [n for n in names if n in fitted]
    txt = seen
    if held and moved:
        txt += (f"; with {', '.join(held)} held, {', '.join(moved)} absorbs any deviation of "
                f"{', '.join(held)} from its value")
        aug = [nominals[n] for n in held if n in nominals]
        if aug:
            txt += (f": on a plant whose {', '.join(aug)} differs from the datasheet, the "
                    f"calibrated {', '.join(moved)} is an effective value and the bank's "
                    f"{', '.join(aug)} estimate stays at nominal")
    elif held:
        txt += "; all of them are held, so nothing is lost"
    return txt
