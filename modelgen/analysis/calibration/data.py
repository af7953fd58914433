"""The recordings a calibration fits, and their preparation onto the fit's grid.

A recording is arrays (:class:`Data`).  It is checked (shape, length, finite values, an input
that moves: else :class:`CalibrationRefused`) and block-averaged onto a grid of step ``h``
(inputs over the block they act on, measurements over the block they observe); the states the
structure allows are reconstructed from the measurements (Savitzky-Golay), for the start of the
fit (:class:`_Prepared`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ...spec import ModelSpec
from .model import _Model
from .options import Options
from .refusals import CalibrationRefused


@dataclass(frozen=True)
class Data:
    """One recording as arrays: ``t`` (n,) s, ``u`` (n, n_u) inputs, ``y`` (n, n_y) measurements,
    in the spec's order and SI units; ``name`` and ``sha256`` identify it in the report."""

    name: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    sha256: str = ""


@dataclass
class _Prepared:
    """One recording on the fit's grid (``G`` steps of ``h`` = ``sub`` samples, ``N`` shooting
    intervals of ``G / N`` steps)."""

    name: str
    U: np.ndarray        # (n_u, G) block-mean inputs on the grid
    Y: np.ndarray        # (n_y, G) block-mean measurements, block j observing (t_j, t_j+1]
    S0: np.ndarray       # (n_s, G + 1) reconstructed states on the grid (scaled), NaN unknown
    N: int               # shooting intervals
    h: float
    sub: int
    t0: float
    sha256: str


@dataclass(frozen=True)
class _Problem:
    """One calibration as the fit sees it: the spec and its model, the fit's and the validation's
    recordings (prepared, and as given), the shooting intervals' CasADi functions by grid
    ``(M, h, sub)`` (built by :func:`calibrate`, extended with their Jacobians by the fit), and the
    options."""

    spec: ModelSpec
    md: _Model
    prep: list[_Prepared]
    vprep: list[_Prepared]
    recordings: list[Data]
    validation: list[Data]
    opt: Options
    Phi: dict = field(default_factory=dict)

    @property
    def where(self) -> str:
        """The fit's recordings by name, as a refusal names them."""
        return ", ".join(d.name for d in self.prep)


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
