"""The nominal trajectory an analysis linearises along, in the estimator's coordinates.

The model's closed-loop truth model (``spec.truth``), driven by a sinusoidal position command
(:class:`ehafdd.command.Command`), noise-free, is simulated and mapped by name into the
estimator's scaled state (:func:`truth_trajectory`); the estimator's own discrete model is
driven open loop by the trajectory's input (:func:`model_trajectory`: the points at which the
time-varying linearisation is taken).  Every array is time first.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ehafdd.command import PAPER_COMMAND, Command

from ..derive import symbolic
from ..errors import ModelSpecError, shown
from ..spec import ModelSpec
from .discrete import compiled_model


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
    c = compiled_model(spec)
    n = traj.n_t
    w0 = traj.w[0] if traj.w.size else np.zeros(0)
    Z, W = c.accumulated("model_step", n - 1, 2)(traj.z[0], w0, traj.u[:-1].T, c.p)
    z = np.vstack([traj.z[:1], np.asarray(Z).T])
    w = np.vstack([traj.w[:1], np.asarray(W).reshape(-1, n - 1).T]) if traj.w.size else traj.w
    yh, _ = c.mapped("measure", n)(z.T, c.p)
    y = np.asarray(yh).T * np.array(symbolic.measurement_scales(spec))
    return Trajectory(traj.t, z, w, traj.u, y, traj.command, f"model:{spec.name}")
