"""Trajectory-based information analysis of an estimator bank: what the data can tell.

This module owns everything that needs a trajectory or the sensor noise:

* the nominal trajectory -- the model's closed-loop truth model (``spec.truth``) driven by a
  sinusoidal position command, noise-free, mapped into the estimator's scaled state;
* the estimator's own discrete model driven open-loop by the trajectory's input (the points at
  which the time-varying linearisation is taken);
* the sensitivities of the measured outputs to the initial augmented state -- products of the
  discrete Jacobians ``Phi(k, k0) = F[k-1] ... F[k0]`` -- collected per measurement into
  observability Gramians (unweighted) and Fisher information matrices (weighted by the sensors'
  noise), and the Cramer-Rao lower bound on the relative standard deviation of every augmented
  parameter;
* a fault-free EKF run of every estimator on noisy synthetic measurements (the same CasADi step
  functions the C bank is generated from), for the spread the filter actually achieves;
* the structural map from physical parameters to the model's coefficients (A21, A32, ...), which
  physical parameters can be recovered from them alone and which only in combination.

The bank's filter tuning is the one the spec declares (:attr:`ModelSpec.tuning`) or arrays the
runtime's configuration parser produced (modelgen never imports :mod:`runtime` and parses no
configuration file).  Every array is time first.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import casadi as ca
import numpy as np
from ehafdd.command import PAPER_COMMAND, Command

from ..derive import symbolic
from ..errors import ModelSpecError, shown
from ..spec import Estimator, ModelSpec, Symbols



# -- compiled CasADi functions, built once per spec ------------------------------------------------

class _Compiled:
    """The scaled discrete model's CasADi functions and their mapped versions (memoised)."""

    def __init__(self, spec: ModelSpec):
        self.dm = symbolic.discrete_model(spec, scaled=True)
        self.fns = symbolic.model_functions(self.dm)
        self.p = constant_vector(spec)
        self._maps: dict = {}

    def mapped(self, key: str, n: int) -> ca.Function:
        if (key, n) not in self._maps:
            self._maps[(key, n)] = self.fns[key].map(n)
        return self._maps[(key, n)]

    def accumulated(self, key: str, n: int, n_accum: int) -> ca.Function:
        if (key, n, "acc") not in self._maps:
            self._maps[(key, n, "acc")] = self.fns[key].mapaccum(f"{key}_acc", n, n_accum, {})
        return self._maps[(key, n, "acc")]


@functools.lru_cache(maxsize=16)
def _compiled(spec: ModelSpec) -> _Compiled:
    return _Compiled(spec)


@functools.lru_cache(maxsize=16)
def _truth_step(ts):
    """One closed-loop truth sample as a CasADi function, and the sensor function."""
    from ..truth import n_p, truth_functions
    fns = truth_functions(ts)
    n_s = len(ts.states)
    cols = [s.column for s in ts.sensors]
    st = ca.SX.sym("st", n_s + 1)
    r = ca.SX.sym("r")
    theta = ca.SX.sym("theta", len(ts.scheduled))
    p = ca.SX.sym("p", n_p(ts))             # constants, then the effects (off: nominal_p)
    xs, integ = st[:n_s], st[n_s]
    y_fb = fns["sensors"](xs, 0, theta, p)[cols.index(ts.feedback)]
    u, integ_next = fns["controller"](y_fb, r, integ, p)
    x_next = fns["rk4"](xs, u, theta, p)
    step = ca.Function("truth_sample", [st, r, theta, p], [ca.vertcat(x_next, integ_next), u, xs],
                       ["st", "r", "theta", "p"], ["st_next", "u", "xs"])
    return step, fns["sensors"], {}


def _truth_maps(ts, n: int) -> tuple[ca.Function, ca.Function]:
    """The truth's sample loop over ``n`` samples and its sensors mapped over ``n`` (memoised)."""
    step, sensors, memo = _truth_step(ts)
    if n not in memo:
        memo[n] = (step.mapaccum("truth_run", n), sensors.map(n))
    return memo[n]


# -- the nominal trajectory --------------------------------------------------------------------

@dataclass(frozen=True)
class Trajectory:
    """A sampled trajectory in the estimator's coordinates (time first).

    Attributes
    ----------
    t : (n_t,) ndarray
        Sample times, s.
    z : (n_t, n_x) ndarray
        Estimator state (physical states then augmented parameters), scaled.
    w : (n_t, n_w) ndarray
        Input states, SI.
    u : (n_t, n_u) ndarray
        Inputs, SI; ``u[k]`` is held over ``[t[k], t[k+1])``.
    y : (n_t, n_y) ndarray
        Noise-free readings of the model's measurements, SI.
    command : Command
    source : str
        ``"truth:<name>"`` or ``"model:<name>"``.
    """

    t: np.ndarray
    z: np.ndarray
    w: np.ndarray
    u: np.ndarray
    y: np.ndarray
    command: Command
    source: str

    @property
    def n_t(self) -> int:
        """Number of samples."""
        return self.t.shape[0]


def truth_spec(spec: ModelSpec):
    """The truth model that ``spec`` declares (``spec.truth``).

    Raises
    ------
    ModelSpecError
        When the spec names no truth model or an unknown one.
    """
    from ..models import TRUTH_MODELS, truth_model
    if not spec.truth:
        raise ModelSpecError(f"{spec.name}.truth: the observability report simulates the nominal "
                             "trajectory with a truth model; declare truth= one of "
                             f"{', '.join(sorted(TRUTH_MODELS))}")
    try:
        return truth_model(spec.truth)
    except ModelSpecError as exc:
        raise ModelSpecError(f"{spec.name}.truth: {exc}") from None


def truth_trajectory(spec: ModelSpec, command: Command = PAPER_COMMAND, duration: float = 0.5,
                     truth=None, p=None) -> Trajectory:
    """Simulate the closed-loop truth model (noise-free, nominal parameters) and map it.

    Parameters
    ----------
    spec : ModelSpec
        The estimator model; its states, input states, inputs and measurements are looked up in
        the truth by name (a state the truth lacks is taken from the truth sensor that measures
        it, e.g. ``Pm`` from the ``pm`` reading ``P1 - P2``).
    command : Command
        Position command in the truth's command unit.
    duration : float
        Length in s; ``round(duration / T)`` samples.
    truth : TruthSpec, optional
        Default :func:`truth_spec` ``(spec)``.
    p : (n_p,) array_like, optional
        The truth's run-time vector (constants, effects, quantisation bits: a scenario's
        ``[plant]``); default its nominal plant.

    Returns
    -------
    Trajectory

    Notes
    -----
    One sample is ``u[k] = controller(y_fb[k], r[k])`` then ``xs[k+1] = rk4(xs[k], u[k])``, as in
    the generated truth loop, with ``r[k] = gain * (offset + amplitude * sin(omega k T))``.  The
    loop runs as one CasADi ``mapaccum``.
    """
    ts = truth_spec(spec) if truth is None else truth
    ratio = truth_ratio(spec.T, ts.T, f"{spec.name}.T", ts.name)
    if not (duration > 0 and math.isfinite(duration)):
        raise ModelSpecError(f"duration: expected a positive number of seconds, "
                             f"got {shown(duration)}")
    n_out = int(round(duration / spec.T))
    n = n_out * ratio          # the truth's own samples; every ratio-th is the estimator's
    values = {c.name: c.value for c in ts.constants}
    from ..truth import nominal_p
    nominal = np.array(nominal_p(ts))
    p = nominal if p is None else np.asarray(p, dtype=float).ravel()
    if p.shape != nominal.shape:
        raise ModelSpecError(f"plant: expected the {nominal.size} run-time values of truth "
                             f"{ts.name} (constants, effects), got {p.size}")
    values = {c.name: float(p[i]) for i, c in enumerate(ts.constants)}   # the plant's
    theta = np.array([values.get(f"{q.name}_nom", np.nan) for q in ts.scheduled])
    if np.isnan(theta).any():
        missing = [q.name for q, v in zip(ts.scheduled, theta) if np.isnan(v)]
        raise ModelSpecError(f"{ts.name}.constants: no nominal value '<name>_nom' for {missing}")
    run, sensors = _truth_maps(ts, n)
    k = np.arange(n)
    ref = ts.reference_gain(values) * (command.offset + command.amplitude
                                       * np.sin(command.omega * k * ts.T))
    s0 = np.r_[np.asarray(ts.initial(values), float), 0.0]
    _, U, XS = run(s0, ref[None, :], theta, p)
    U = np.asarray(U).reshape(n)
    XS = np.asarray(XS)
    Y = np.asarray(sensors(XS, U[None, :], theta, p))     # (n_ch, n)
    pick = slice(None, None, ratio)
    return _map_truth(spec, ts, XS.T[pick], U[pick], Y.T[pick], theta, command, n_out, ref[pick])


def truth_ratio(T: float, truth_T: float, field: str, truth_name: str) -> int:
    """Truth samples per estimator sample: ``T / truth_T``, an integer >= 1 (a bank generated
    for a longer period sees every R-th sample of the truth, simulated at its own fine step).

    Raises
    ------
    ModelSpecError
        ``T`` is not an integer multiple of the truth's period.
    """
    ratio = int(round(T / truth_T))
    if ratio < 1 or not math.isclose(ratio * truth_T, T, rel_tol=1e-9):
        raise ModelSpecError(f"{field}: the truth model {truth_name} samples at {truth_T} s and "
                             f"the estimator at {T} s; the estimator's period must be an integer "
                             f"multiple of the truth's (e.g. {max(1, ratio) * truth_T:g} s)")
    return ratio


def _map_truth(spec, ts, xs, u, y, theta, command, n, ref=None) -> Trajectory:
    """Express a truth run in the estimator's coordinates (by name).

    States are taken from the truth's states of the same name; a state the truth does not carry
    is solved from the truth sensor of a measurement that is affine in it, given the states
    already mapped (``Pm`` from ``pm = P1 - P2``; a controller state from the coil current).
    Inputs are the truth's actuator input or its reference (``ts.reference``, e.g. the position
    command ``x_d``); input states the truth does not carry are propagated from zero with their
    known dynamics, as the bank does.
    """
    truth_states = [q.name for q in ts.states]
    columns = [s.column for s in ts.sensors]
    scheduled = [q.name for q in ts.scheduled]
    values = spec.constant_values()
    pv = np.array([values[c.name] for c in spec.constants])
    dm = symbolic.discrete_model(spec, scaled=False)
    uu = np.empty((n, len(spec.inputs)))
    for i, q in enumerate(spec.inputs):
        if q.name == ts.input.name:
            uu[:, i] = u
        elif q.name == ts.reference.name and ref is not None:
            uu[:, i] = ref
        else:
            raise ModelSpecError(f"{spec.name}.inputs.{q.name}: the truth model {ts.name} is "
                                 f"driven by {ts.input.name!r} and knows its reference "
                                 f"{ts.reference.name!r}; an input must be named after one of them")
    X = np.full((n, spec.n_x), np.nan)
    for i, q in enumerate(spec.parameters):
        val = theta[scheduled.index(q.name)] if q.name in scheduled else values[q.nominal]
        X[:, len(spec.states) + i] = val
    missing = []
    for i, q in enumerate(spec.states):
        if q.name in truth_states:
            X[:, i] = xs[:, truth_states.index(q.name)]
        else:
            missing.append(i)
    used = set()
    while missing:
        progress = False
        for i in list(missing):
            src = _solving_measurement(spec, dm, i, columns, used, missing)
            if src is None:
                continue
            j, h0_fn, slope_fn = src
            Xi = X.copy()
            Xi[:, i] = 0.0
            h0 = np.asarray(h0_fn(Xi.T, pv)).ravel()
            slope = np.asarray(slope_fn(Xi.T, pv)).ravel()
            X[:, i] = (y[:, columns.index(spec.measurements[j].name)] - h0) / slope
            used.add(j)
            missing.remove(i)
            progress = True
        if not progress:
            q = spec.states[missing[0]]
            raise ModelSpecError(f"{spec.name}.states.{q.name}: the truth model {ts.name} has no "
                                 f"state of that name ({', '.join(truth_states)}) and no sensor "
                                 "column of a measurement affine in it; rename it to match")
    z = X / np.array(symbolic.state_scales(spec))
    w = np.zeros((n, len(spec.input_states)))
    known = [q.name in truth_states for q in spec.input_states]
    for i, q in enumerate(spec.input_states):
        if known[i]:
            w[:, i] = xs[:, truth_states.index(q.name)]
    if not all(known):
        # start where the input held at its first value leaves them (one Newton step: exact for
        # dynamics affine in w, e.g. a command memory or a first-order lag), then propagate
        step = ca.Function("w_next", [dm.w, dm.z, dm.u, dm.p], [dm.w_next])
        J = ca.Function("J", [dm.w, dm.z, dm.u, dm.p], [ca.jacobian(dm.w_next, dm.w)])
        w_zero = np.zeros(w.shape[1])
        res = np.asarray(step(w_zero, X[0], uu[0], pv)).ravel()
        Jw = np.asarray(J(w_zero, X[0], uu[0], pv)) - np.eye(w.shape[1])
        w0 = np.linalg.lstsq(Jw, -res, rcond=None)[0]
        W = np.asarray(step.mapaccum("w_run", n)(w0, X.T, uu.T, pv)).reshape(w.shape[1], n).T
        for i, k in enumerate(known):
            if not k:
                w[0, i] = w0[i]
                w[1:, i] = W[:-1, i]
    yy = np.empty((n, len(spec.measurements)))
    for j, m in enumerate(spec.measurements):
        if m.name not in columns:
            raise ModelSpecError(f"{spec.name}.measurements.{m.name}: the truth model {ts.name} "
                                 "has no sensor column of that name; expected one of "
                                 f"{', '.join(columns)}")
        yy[:, j] = y[:, columns.index(m.name)]
    return Trajectory(np.arange(n) * spec.T, z, w, uu, yy, command, f"truth:{ts.name}")


def _solving_measurement(spec, dm, i, columns, used, missing):
    """A measurement read by a truth sensor, affine in state ``i`` and free of the other missing
    states: ``(index, h(X with X_i = 0), dh/dX_i)`` as CasADi functions of ``(X, p)`` (SI)."""
    zi = dm.z[i]
    for j, m in enumerate(spec.measurements):
        if j in used or m.name not in columns:
            continue
        hj = dm.h[j]
        if not ca.depends_on(hj, zi):
            continue
        if any(ca.depends_on(hj, dm.z[o]) for o in missing if o != i):
            continue
        slope = ca.jacobian(hj, zi)
        if ca.depends_on(slope, zi):
            continue                        # not affine in the state
        zero = ca.vertcat(*[0 if r == i else dm.z[r] for r in range(spec.n_x)])
        h0 = ca.substitute(hj, dm.z, zero)
        return (j, ca.Function("h0", [dm.z, dm.p], [h0]),
                ca.Function("slope", [dm.z, dm.p], [slope]))
    return None


def model_trajectory(spec: ModelSpec, traj: Trajectory) -> Trajectory:
    """The estimator's own discrete model driven open loop by ``traj.u`` from ``traj``'s start.

    Returns a :class:`Trajectory` whose ``y`` are the model's noise-free outputs (SI).
    """
    c = _compiled(spec)
    n = traj.n_t
    w0 = traj.w[0] if traj.w.size else np.zeros(0)
    Z, W = c.accumulated("model_step", n - 1, 2)(traj.z[0], w0, traj.u[:-1].T, c.p)
    z = np.vstack([traj.z[:1], np.asarray(Z).T])
    w = np.vstack([traj.w[:1], np.asarray(W).reshape(-1, n - 1).T]) if traj.w.size else traj.w
    yh, _ = c.mapped("measure", n)(z.T, c.p)
    y = np.asarray(yh).T * np.array(symbolic.measurement_scales(spec))
    return Trajectory(traj.t, z, w, traj.u, y, traj.command, f"model:{spec.name}")


def constant_vector(spec: ModelSpec, overrides: Mapping[str, float] | None = None) -> np.ndarray:
    """The constants of ``spec`` in declaration order (SI), some replaced by ``overrides``."""
    values = spec.constant_values()
    for key, val in (overrides or {}).items():
        if key not in values:
            raise ModelSpecError(f"{spec.name}: no constant named {key!r}")
        values[key] = float(val)
    return np.array([values[c.name] for c in spec.constants], dtype=float)


# -- the time-varying linearisation and its Gramians -----------------------------------------------

def linearisation(spec: ModelSpec, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Discrete Jacobians along a trajectory, scaled coordinates.

    Returns
    -------
    F : (n_t, n_x, n_x) ndarray
        ``df/dz`` at ``(z[k], w[k], u[k])``: ``z[k+1] ~ F[k] z[k]``.
    H : (n_t, n_y, n_x) ndarray
        ``dh/dz`` at ``z[k]`` for every measurement (scaled).
    """
    c = _compiled(spec)
    n, n_x, n_y = traj.n_t, spec.n_x, len(spec.measurements)
    w = traj.w.T if traj.w.size else np.zeros((0, n))
    F = np.asarray(c.mapped("jacobian_F", n)(traj.z.T, w, traj.u.T, c.p))
    _, H = c.mapped("measure", n)(traj.z.T, c.p)
    F = F.reshape(n_x, n, n_x).transpose(1, 0, 2)
    H = np.asarray(H).reshape(n_y, n, n_x).transpose(1, 0, 2)
    return F, H


@dataclass(frozen=True)
class ChunkGramians:
    """Per-measurement Gramians of consecutive chunks of a linearised trajectory.

    ``G[c, j]`` (n_x, n_x) is ``sum_k Phi(k, k_c)' h_j[k]' h_j[k] Phi(k, k_c)`` over the samples
    ``k`` of chunk ``c`` (starting at ``k_c = k0 + c L``), ``Phi_chunk[c]`` the chunk's transition
    ``Phi(k_{c+1}, k_c)``; ``k_start[c]`` the chunk's first sample; ``length[c]`` its sample count.
    """

    G: np.ndarray            # (n_c, n_y, n_x, n_x)
    Phi_chunk: np.ndarray    # (n_c, n_x, n_x)
    k_start: np.ndarray      # (n_c,)
    length: np.ndarray       # (n_c,)

    def window(self) -> np.ndarray:
        """Per-measurement Gramians of the whole span, from its first sample: (n_y, n_x, n_x).

        Notes
        -----
        ``W = sum_c Psi_c' G_c Psi_c`` with ``Psi_0 = I`` and ``Psi_{c+1} = Phi_chunk[c] Psi_c``:
        exact chaining, no inverse of a transition matrix.
        """
        n_c, n_y, n_x, _ = self.G.shape
        W = np.zeros((n_y, n_x, n_x))
        Psi = np.eye(n_x)
        for c in range(n_c):
            W += Psi.T @ self.G[c] @ Psi
            Psi = self.Phi_chunk[c] @ Psi
        return W


def chunk_gramians(F: np.ndarray, H: np.ndarray, chunk: int) -> ChunkGramians:
    """Gramians of consecutive chunks of ``chunk`` samples, computed for all chunks at once.

    Parameters
    ----------
    F : (n_t, n_x, n_x) ndarray
    H : (n_t, n_y, n_x) ndarray
    chunk : int
        Samples per chunk (the last chunk may be shorter).

    Returns
    -------
    ChunkGramians
    """
    n_t, n_x, _ = F.shape
    n_y = H.shape[1]
    if chunk < 1:
        raise ModelSpecError(f"chunk: expected at least 1 sample, got {chunk}")
    n_c = -(-n_t // chunk)
    pad = n_c * chunk - n_t
    if pad:
        F = np.concatenate([F, np.broadcast_to(np.eye(n_x), (pad, n_x, n_x))])
        H = np.concatenate([H, np.zeros((pad, n_y, n_x))])
    Fc = F.reshape(n_c, chunk, n_x, n_x)
    Hc = H.reshape(n_c, chunk, n_y, n_x)
    Phi = np.broadcast_to(np.eye(n_x), (n_c, n_x, n_x)).copy()
    G = np.zeros((n_c, n_y, n_x, n_x))
    for i in range(chunk):
        S = Hc[:, i] @ Phi                         # (n_c, n_y, n_x) output sensitivities
        G += S[..., :, None] * S[..., None, :]
        Phi = Fc[:, i] @ Phi
    k_start = np.arange(n_c) * chunk
    length = np.minimum(chunk, n_t - k_start)
    return ChunkGramians(G, Phi, k_start, length)


def window_gramians(F: np.ndarray, H: np.ndarray, k0: int, n: int, chunk: int = 500) -> np.ndarray:
    """Per-measurement Gramians over ``[k0, k0 + n)`` relative to the state at ``k0``.

    Returns
    -------
    (n_y, n_x, n_x) ndarray
        ``W_j = sum_{k=k0}^{k0+n-1} Phi(k, k0)' h_j[k]' h_j[k] Phi(k, k0)`` (scaled units).
    """
    if k0 < 0 or n < 1 or k0 + n > F.shape[0]:
        raise ModelSpecError(f"window: samples [{k0}, {k0 + n}) are outside the trajectory of "
                             f"{F.shape[0]} samples; shorten the window or lengthen the run")
    return chunk_gramians(F[k0:k0 + n], H[k0:k0 + n], min(chunk, n)).window()


def estimator_gramian(spec: ModelSpec, est: Estimator, per_measurement: np.ndarray,
                      noise_std: Mapping[str, float] | None = None) -> np.ndarray:
    """Combine per-measurement Gramians for one estimator.

    With ``noise_std`` None the unweighted observability Gramian (scaled outputs) is returned;
    otherwise the Fisher information ``sum_j W_j / r_j`` with ``r_j = (sigma_j / scale_j)^2``.

    Parameters
    ----------
    per_measurement : (n_y, n_x, n_x) ndarray
    noise_std : mapping of measurement name to std in SI, optional
    """
    out = np.zeros(per_measurement.shape[1:])
    for j in symbolic.measurement_indices(spec, est):
        m = spec.measurements[j]
        if noise_std is None:
            out += per_measurement[j]
        else:
            sigma = float(noise_std[m.name])
            if not (sigma > 0 and math.isfinite(sigma)):
                raise ModelSpecError(f"{spec.name}.measurements.{m.name}.noise_std: expected a "
                                     f"positive std for the Fisher information, got {shown(sigma)}")
            out += per_measurement[j] / (sigma / m.scale) ** 2
    return 0.5 * (out + out.T)


def noise_levels(spec: ModelSpec, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Sensor noise std per measurement (SI): the declared ``noise_std``, some overridden."""
    out = {m.name: m.noise_std for m in spec.measurements}
    for key, val in (overrides or {}).items():
        if key not in out:
            raise ModelSpecError(f"noise_std: unknown measurement {key!r}; expected one of "
                                 f"{', '.join(out)}")
        out[key] = float(val)
    return out


def singular_summary(W: np.ndarray) -> dict:
    """Smallest and largest singular value and the condition number of a Gramian."""
    s = np.linalg.svd(W, compute_uv=False)
    smin, smax = float(s[-1]), float(s[0])
    return {"min_singular_value": smin, "max_singular_value": smax,
            "condition_number": float(smax / smin) if smin > 0 else math.inf,
            "singular_values": [float(v) for v in s]}


def crlb_std(fim: np.ndarray) -> np.ndarray:
    """Cramer-Rao lower bound on the std of every coordinate: ``sqrt(diag(FIM^-1))``.

    A coordinate with a component along the null space of ``FIM`` gets ``inf``; the others are
    taken from the pseudo-inverse on the identifiable subspace (exact when ``FIM`` is regular).

    Parameters
    ----------
    fim : (n, n) ndarray, symmetric positive semi-definite

    Returns
    -------
    (n,) ndarray
    """
    d = np.sqrt(np.clip(np.diag(fim), 0, None))
    n = fim.shape[0]
    out = np.full(n, math.inf)
    live = d > 0
    if not live.any():
        return out
    Ds = 1.0 / d[live]
    Fs = fim[np.ix_(live, live)] * Ds[:, None] * Ds[None, :]   # unit diagonal (Jacobi scaling)
    lam, V = np.linalg.eigh(0.5 * (Fs + Fs.T))
    tol = max(lam[-1], 0) * Fs.shape[0] * 1e3 * np.finfo(float).eps
    keep = lam > tol
    inv_diag = (V[:, keep] ** 2 / lam[keep]).sum(axis=1)
    in_null = (V[:, ~keep] ** 2).sum(axis=1) > 1e-12
    std = np.sqrt(inv_diag) * Ds
    std[in_null] = math.inf
    out[np.flatnonzero(live)] = std
    return out


def parameter_rel_std(spec: ModelSpec, std_scaled: np.ndarray) -> dict[str, float]:
    """Relative std of every augmented parameter (keyed by its fault name) from scaled stds."""
    n_s = len(spec.states)
    values = spec.constant_values()
    return {q.fault: float(std_scaled[n_s + i] * q.scale / values[q.nominal])
            for i, q in enumerate(spec.parameters)}


# -- the bank's filter tuning ---------------------------------------------------------------------

@dataclass(frozen=True)
class FilterTuning:
    """Filter tuning in the scaled coordinates, per estimator (rows in bank order)."""

    q: np.ndarray          # (n_est, n_x) per-step variances
    p0: np.ndarray         # (n_est, n_x) initial variances
    z0: np.ndarray         # (n_est, n_x)
    r_std: np.ndarray      # (n_est, n_y) SI
    lo: np.ndarray         # (n_x,)
    hi: np.ndarray         # (n_x,)
    threshold: dict        # parameter name -> relative residual threshold
    source: str
    flags_off: tuple = ()  # flags (``FS3``, ...) the configuration switches off (threshold inf)


def filter_tuning(spec: ModelSpec, tuning: Mapping | None = None) -> FilterTuning:
    """The bank's tuning as arrays.

    Parameters
    ----------
    tuning : mapping, optional
        Arrays already validated by the runtime's parser of bank configurations (what
        ``ehafdd observability --config`` hands over: ``q``, ``p0``, ``z0``, ``r_std``, ``lo``,
        ``hi``, ``threshold``, ``source``).  Without it, the tuning the spec declares
        (:attr:`ModelSpec.tuning`, the model's own data; the runtime validates the same data
        from the manifest, and a test checks that both give the same arrays).

    Raises
    ------
    ModelSpecError
        A declared tuning whose shape does not fit the spec.
    """
    if tuning is not None and "q" in tuning:
        arr = {k: np.asarray(tuning[k], dtype=float) for k in ("q", "p0", "z0", "r_std", "lo", "hi")}
        return FilterTuning(**arr, threshold=dict(tuning["threshold"]),
                            source=str(tuning.get("source", "configuration")),
                            flags_off=tuple(tuning.get("flags_off", ())))
    data = dict(spec.tuning if tuning is None else tuning)
    source = f"declared tuning of {spec.name}" if data else "defaults"
    names_x = [q.name for q in spec.estimator_states]
    names_y = [m.name for m in spec.measurements]
    scale_x = np.array(symbolic.state_scales(spec))
    values = spec.constant_values()
    filt = data.get("filter", {})
    est_names = [e.name for e in spec.bank]

    def vec(table, names, default, where):
        out = np.array(default, dtype=float)
        if not isinstance(table, Mapping):
            raise ModelSpecError(f"{spec.name}.tuning.{where}: expected a table, got {table!r}")
        for key, val in table.items():
            if key not in names:
                raise ModelSpecError(f"{spec.name}.tuning.{where}.{key}: unknown name; expected "
                                     f"one of {', '.join(names)}")
            out[names.index(key)] = float(val)
        return out

    x0_default = np.array([0.0] * len(spec.states) + [values[q.nominal] for q in spec.parameters])
    n_est = len(spec.bank)
    q = np.zeros((n_est, spec.n_x))
    p0 = np.zeros((n_est, spec.n_x))
    z0 = np.zeros((n_est, spec.n_x))
    r_std = np.zeros((n_est, len(names_y)))
    for e, name in enumerate(est_names):
        over = filt.get(name, {})

        def merged(key, names, default):
            base = vec(filt.get(key, {}), names, default, f"filter.{key}")
            return vec(over.get(key, {}), names, base, f"filter.{name}.{key}")

        q[e] = merged("q_rate", names_x, np.zeros(spec.n_x)) ** 2 * spec.T
        p0[e] = merged("p0_std", names_x, np.ones(spec.n_x)) ** 2
        z0[e] = merged("x0", names_x, x0_default) / scale_x
        r_std[e] = merged("r_std", names_y, [m.noise_std for m in spec.measurements])
    lo = np.full(spec.n_x, -1e300)
    hi = np.full(spec.n_x, 1e300)
    for i, par in enumerate(spec.parameters):
        j = len(spec.states) + i
        nominal = values[par.nominal]
        lo[j] = par.bounds[0] * nominal / par.scale
        hi[j] = min(par.bounds[1] * nominal / par.scale, 1e300)
    thr = {par.name: 0.3 for par in spec.parameters}
    thr.update({k: float(v) for k, v in data.get("residuals", {}).get("threshold", {}).items()})
    return FilterTuning(q, p0, z0, r_std, lo, hi, thr, source)


# -- a fault-free EKF run of each estimator --------------------------------------------------------

def ekf_run(spec: ModelSpec, traj: Trajectory, tuning: FilterTuning, est: Estimator,
            noise_std: Mapping[str, float], input_noise_std: Sequence[float] = (),
            seed: int = 0) -> dict:
    """Run one estimator of the bank (its CasADi EKF step) on noisy synthetic measurements.

    Parameters
    ----------
    traj : Trajectory
        Truth trajectory; its ``y`` gets white noise of ``noise_std`` (SI), its ``u`` white noise
        of ``input_noise_std`` (the measured input, as the runtime records it).
    tuning : FilterTuning
        The bank configuration.  The filter's ``R`` is the configured ``r_std`` of the estimator,
        scaled by ``noise_std / declared noise_std`` of each measurement -- so a noise study
        changes the data and the filter alike and keeps any per-estimator inflation of ``R``.
    noise_std : mapping of measurement name to std, SI
    seed : int
        Seed of the noise (numpy ``default_rng``); the same seed gives the same noise for every
        estimator.

    Returns
    -------
    dict
        As :func:`ekf_filter`, which runs the filter on the noisy data.
    """
    rng = np.random.default_rng(seed)
    sig = np.array([noise_std[m.name] for m in spec.measurements])
    declared = np.array([m.noise_std for m in spec.measurements])
    y = traj.y + rng.standard_normal(traj.y.shape) * sig
    u = traj.u.copy()
    if len(input_noise_std):
        u = u + rng.standard_normal(u.shape) * np.asarray(input_noise_std, float)
    e = [b.name for b in spec.bank].index(est.name)
    r_std = tuning.r_std[e] * np.where(declared > 0, sig / np.where(declared > 0, declared, 1), 1)
    return ekf_filter(spec, tuning, est, u, y, r_std)


EKF_CHUNK = 2000      # samples per mapaccum: building one over the whole run costs more than it runs


@functools.lru_cache(maxsize=32)
def _ekf_chunk_run(spec: ModelSpec, est_name: str, chunk: int) -> ca.Function:
    est = next(e for e in spec.bank if e.name == est_name)
    step = symbolic.ekf_step_function(_compiled(spec).dm, est, 2 ** len(est.measurements) - 1)
    return step.mapaccum(f"{step.name()}_run", chunk, 3, {})


def ekf_filter(spec: ModelSpec, tuning: FilterTuning, est: Estimator, u: np.ndarray,
               y: np.ndarray, r_std: np.ndarray | None = None,
               p: np.ndarray | None = None) -> dict:
    """Filter recorded inputs and measurements with one estimator's CasADi EKF step.

    Parameters
    ----------
    u : (n_t, n_u) ndarray
        Inputs, SI.
    y : (n_t, n_y) ndarray
        Measurements, SI (every model measurement; the estimator reads its own).
    r_std : (n_y,) ndarray, optional
        Measurement std of the filter's ``R`` (SI); default the configured ``r_std``.
    p : (n_p,) ndarray, optional
        The filter model's constants (SI); default the spec's.

    Returns
    -------
    dict
        ``z`` (n_t, n_x) scaled estimates (``z[0]`` the initial guess), ``P_diag`` (n_t, n_x),
        ``r_std``.

    Notes
    -----
    The runtime's sample loop: at ``k = 0`` the filter only starts; at ``k >= 1`` it predicts with
    ``u[k-1]`` and updates with ``y[k]`` (every measurement of the estimator present), the steps
    chained by CasADi ``mapaccum`` chunks of :data:`EKF_CHUNK` samples (the last one padded by
    repeating its final sample; the padding's results are dropped).
    """
    e = [b.name for b in spec.bank].index(est.name)
    n = u.shape[0]
    if y.shape != (n, len(spec.measurements)) or u.shape != (n, len(spec.inputs)):
        raise ModelSpecError(f"ekf_filter: expected u ({n}, {len(spec.inputs)}) and y "
                             f"({n}, {len(spec.measurements)}); got {u.shape} and {y.shape}")
    r_std = tuning.r_std[e] if r_std is None else np.asarray(r_std, float)
    r = (r_std / np.array(symbolic.measurement_scales(spec))) ** 2
    p = constant_vector(spec) if p is None else np.asarray(p, float)
    n_s = n - 1
    chunk = min(EKF_CHUNK, max(1, n_s))
    run = _ekf_chunk_run(spec, est.name, chunk)
    pad = (-n_s) % chunk
    U = np.vstack([u[:-1], np.repeat(u[-2:-1], pad, axis=0)]).T if n_s else np.zeros((u.shape[1], 0))
    Y = np.vstack([y[1:], np.repeat(y[-1:], pad, axis=0)]).T if n_s else np.zeros((y.shape[1], 0))
    z, P = tuning.z0[e], np.diag(tuning.p0[e])
    w = np.zeros(len(spec.input_states))
    Zs, Ps = [], []
    n_x = spec.n_x
    for a in range(0, n_s + pad, chunk):
        Zc, Pc, Wc, _, _, _ = run(z, P, w, U[:, a:a + chunk], Y[:, a:a + chunk], p, tuning.q[e],
                                  r, tuning.lo, tuning.hi)
        Zc, Pc = np.asarray(Zc), np.asarray(Pc)
        z, P = Zc[:, -1], Pc[:, -n_x:]
        w = np.asarray(Wc)[:, -1] if len(spec.input_states) else w
        Zs.append(Zc.T)
        Ps.append(Pc.reshape(n_x, chunk, n_x))
    Z = np.concatenate(Zs)[:n_s] if Zs else np.zeros((0, n_x))
    Pd = np.einsum("iki->ki", np.concatenate(Ps, axis=1))[:n_s] if Ps else np.zeros((0, n_x))
    return {"z": np.vstack([tuning.z0[e][None, :], Z]),
            "P_diag": np.vstack([tuning.p0[e][None, :], Pd]),
            "r_std": r_std}


def ekf_spread(spec: ModelSpec, run: dict, traj: Trajectory, k_from: int,
               k_to: int | None = None) -> dict:
    """Relative spread, bias and the filter's own predicted std of each parameter estimate.

    Computed over the samples ``k_from <= k < k_to`` (default to the end) and keyed by the
    parameters' fault names:
    ``rel_std`` the std of ``estimate / true - 1``, ``rel_bias`` its mean, ``rel_std_predicted``
    the mean of ``sqrt(P_ii)`` relative to the true value, ``diverged`` when non-finite.
    """
    n_s = len(spec.states)
    sl = slice(k_from, traj.n_t if k_to is None else k_to)
    out = {"rel_std": {}, "rel_bias": {}, "rel_std_predicted": {}, "diverged": False}
    for i, q in enumerate(spec.parameters):
        j = n_s + i
        true = traj.z[sl, j]
        zi = run["z"][sl, j]
        if not np.isfinite(zi).all():
            out["diverged"] = True
            out["rel_std"][q.fault] = math.inf
            out["rel_bias"][q.fault] = math.inf
            out["rel_std_predicted"][q.fault] = math.inf
            continue
        rel = zi / true - 1
        out["rel_std"][q.fault] = float(np.std(rel))
        out["rel_bias"][q.fault] = float(np.mean(rel))
        out["rel_std_predicted"][q.fault] = float(np.mean(np.sqrt(np.clip(
            run["P_diag"][sl, j], 0, None)) / true))
    return out


# -- physical parameters from the model's coefficients ---------------------------------------------

def model_coefficients(spec: ModelSpec) -> list[dict]:
    """The coefficients of the model's linear(ised) state equations as functions of its parameters.

    A coefficient is a non-zero entry of ``d xdot_i / d (states, input states, inputs)`` at rest
    (every state, input state and input zero; parameters free), in SI: ``A{i}{j}`` for a state
    column and ``B{i}{j}`` for an input-side column (input states, then inputs), 1-based as in
    the paper (A21 = -Ksd / (m lT^2), A32 = -4 beta A / Vo, B31 = 4 beta C1g / Vo, ...).

    Returns
    -------
    list of dict
        ``name``, ``row`` (state), ``column``, ``value`` (at nominal), ``exponents``
        (``{parameter: power}`` when the coefficient is a monomial of the parameters, else None),
        ``factor`` (the numeric factor of the monomial), ``expression`` (CasADi's text).
    """
    par_names = [q.name for q in spec.parameters] + [c.name for c in spec.constants]
    pv = {q.name: spec.constant(q.nominal).value for q in spec.parameters}
    pv.update(spec.constant_values())
    syms = {name: ca.SX.sym(name) for name in par_names}
    xs = [ca.SX.sym(q.name) for q in spec.states]
    ws = [ca.SX.sym(q.name) for q in spec.input_states]
    us = [ca.SX.sym(q.name) for q in spec.inputs]
    table = dict(syms)
    table.update({q.name: s for q, s in zip(spec.states, xs)})
    table.update({q.name: s for q, s in zip(spec.input_states, ws)})
    table.update({q.name: s for q, s in zip(spec.inputs, us)})
    dyn = spec.dynamics(Symbols(table))
    cols = xs + ws + us
    col_names = [q.name for q in spec.states] + [q.name for q in spec.input_states] + \
        [q.name for q in spec.inputs]
    psym = ca.vertcat(*[syms[n] for n in par_names])
    v_nom = np.array([pv[n] for n in par_names])
    rng = np.random.default_rng(12345)
    out = []
    for i, q in enumerate(spec.states):
        expr = ca.SX(dyn[q.name])
        for j, c in enumerate(cols):
            d = ca.jacobian(expr, c)
            d = ca.substitute(d, ca.vertcat(*cols), ca.DM.zeros(len(cols)))
            f = ca.Function("c", [psym], [d])
            val = float(f(v_nom))
            if val == 0.0 or not math.isfinite(val):
                continue
            kind = "A" if j < len(xs) else "B"
            jj = j + 1 if j < len(xs) else j - len(xs) + 1
            # a monomial c = k prod p^e  <=>  d log|c| / d log p constant and integer
            g = ca.Function("g", [psym], [ca.jacobian(d, psym) * psym.T / d])
            e1 = np.asarray(g(v_nom)).ravel()
            e2 = np.asarray(g(v_nom * rng.uniform(0.5, 2.0, v_nom.shape))).ravel()
            exps = None
            factor = None
            if np.allclose(e1, e2, atol=1e-9) and np.allclose(e1, np.round(e1), atol=1e-9):
                exps = {n: int(round(x)) for n, x in zip(par_names, e1) if round(x) != 0}
                factor = val / math.prod(pv[n] ** k for n, k in exps.items())
            out.append({"name": f"{kind}{i + 1}{jj}", "row": q.name, "column": col_names[j],
                        "value": val, "exponents": exps, "factor": factor,
                        "expression": str(d)})
    return out


def _format_monomial(exps: Mapping[str, int], factor: float | None) -> str:
    num = [n if k == 1 else f"{n}^{k}" for n, k in exps.items() if k > 0]
    den = [n if k == -1 else f"{n}^{-k}" for n, k in exps.items() if k < 0]
    f = "" if factor is None else (f"{factor:g}" if abs(abs(factor) - 1) > 1e-12 else
                                   ("-" if factor < 0 else ""))
    top = " ".join(num) or "1"
    s = f"{f} {top}".strip() if f not in ("", "-") else f"{f}{top}"
    return s + (" / (" + " ".join(den) + ")" if len(den) > 1 else (" / " + den[0] if den else ""))


def physical_parameters(spec: ModelSpec, max_known: int = 2) -> dict:
    """Which physical parameters the model's coefficients determine, alone or in combination.

    Works on ``log |c| = log |k| + M log p`` (every coefficient a monomial ``k prod p^e``; a
    non-monomial coefficient is reported and left out of the algebra).  Parameter ``p_i`` is
    recoverable from the coefficients iff ``e_i`` lies in the row space of ``M``; the null space
    of ``M`` lists the scalings of parameters that leave every coefficient unchanged (only
    combinations invariant to them can be recovered: the indirect approach, Isermann).

    Parameters
    ----------
    max_known : int
        Size up to which minimal sets of *known* parameters are listed that make each augmented
        parameter recoverable.

    Returns
    -------
    dict
        ``coefficients`` (see :func:`model_coefficients`, with ``formula``), ``parameters``
        involved, ``rank``, ``recoverable_alone``, ``only_in_combination``, ``not_involved``,
        ``invariant_scalings`` (list of ``{parameter: power}``), and ``augmented``: per augmented
        parameter the coefficients that carry it and the minimal known sets.
    """
    coefs = model_coefficients(spec)
    mono = [c for c in coefs if c["exponents"] is not None]
    names = sorted({n for c in mono for n in c["exponents"]},
                   key=lambda n: ([q.name for q in spec.parameters] +
                                  [c.name for c in spec.constants]).index(n))
    for c in coefs:
        c["formula"] = (_format_monomial(c["exponents"], c["factor"]) if c["exponents"] is not None
                        else c["expression"])
    nominals = {q.nominal for q in spec.parameters}
    all_names = [q.name for q in spec.parameters] + [c.name for c in spec.constants
                                                     if c.name not in nominals]
    not_involved = [n for n in all_names if n not in names]
    M = np.array([[c["exponents"].get(n, 0) for n in names] for c in mono], dtype=float)
    if M.size == 0:
        M = np.zeros((0, len(names)))
    rank = int(np.linalg.matrix_rank(M)) if M.size else 0

    def in_rowspace(rows: np.ndarray, vec: np.ndarray) -> bool:
        if rows.size == 0:
            return False
        return np.linalg.matrix_rank(np.vstack([rows, vec])) == np.linalg.matrix_rank(rows)

    eye = np.eye(len(names))
    alone = [n for i, n in enumerate(names) if in_rowspace(M, eye[i])]
    combo = [n for n in names if n not in alone]
    # integer basis of the null space (exact, via SymPy) -- the invariant scalings
    import sympy
    scalings = []
    if M.size:
        for v in sympy.Matrix(M.astype(int).tolist()).nullspace():
            den = sympy.ilcm(*[sympy.fraction(x)[1] for x in v])
            vi = [int(x * den) for x in v]
            g = math.gcd(*vi) or 1
            vi = [x // g for x in vi]
            if next((x for x in vi if x != 0), 0) < 0:
                vi = [-x for x in vi]
            scalings.append({n: x for n, x in zip(names, vi) if x != 0})
    augmented = {}
    for q in spec.parameters:
        carriers = [c["name"] for c in mono if q.name in c["exponents"]]
        minimal: list[list[str]] = []
        if q.name in names:
            i = names.index(q.name)
            others = [n for n in names if n != q.name]
            for size in range(0, max_known + 1):
                for known in itertools.combinations(others, size):
                    if any(set(m) <= set(known) for m in minimal):
                        continue
                    rows = np.vstack([M] + [eye[names.index(k)] for k in known]) if known else M
                    if in_rowspace(rows, eye[i]):
                        minimal.append(list(known))
        augmented[q.name] = {"fault": q.fault, "coefficients": carriers,
                             "minimal_known_sets": minimal}
    return {"coefficients": coefs, "parameters": names, "rank": rank,
            "recoverable_alone": alone, "only_in_combination": combo,
            "not_involved": not_involved, "invariant_scalings": scalings,
            "augmented": augmented}
