"""Observability, identifiability and isolability report of a model's EKF bank.

This module owns the rank analyses and assembles the report (``ehafdd observability``; its
Markdown, figure and JSON are written by :mod:`modelgen.report.observability`):

* the nonlinear observability codistribution -- gradients of the Lie derivatives of the measured
  outputs along the dynamics, built symbolically with CasADi -- its generic rank, where the rank
  drops, and its rank and condition number along the nominal trajectory in the model's scaled
  coordinates (in SI a plain rank test is meaningless: the columns differ by 1e12);
* the frozen linearisation at points of the trajectory: rank and singular values of the
  linearised observability matrix, python-control's ``obsv`` as the reference, and the PBH
  bound that caps a single-output subset with two constant parameters at ``n - 1``;
* the observability Gramian of the discrete time-varying linearisation over a window, checked
  against an empirical (perturbation) Gramian, along the trajectory and over a short sweep of the
  command's amplitude and frequency;
* the assembly of :mod:`modelgen.analysis.identifiability` (Fisher information, Cramer-Rao
  bounds, EKF spread, physical parameters) and :mod:`modelgen.analysis.isolability` (signature
  matrix) into one report.

Everything is derived from the :class:`~modelgen.spec.ModelSpec`; a changed model gives a new
report without code changes.

Input-side state
----------------
The known input state ``w`` (for the EHA the valve lag ``i_v``) is appended to the state with its
known dynamics and the input ``u`` (the coil current) is held constant over a sample -- the truth
applies it through a zero-order hold, so within a sample its derivatives are exactly zero.  The
Lie derivatives are taken along that augmented drift; their gradients are taken with respect to
the estimator state only, because ``w`` is known.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from ehafdd.command import PAPER_COMMAND, Command

from . import identifiability as idf
from . import isolability as iso
from . import robustness as rob
from ..derive import symbolic
from ..errors import ModelSpecError
from ..spec import Estimator, ModelSpec, Symbols
from .discrete import compiled_model
from .trajectory import Trajectory

EPS = np.finfo(float).eps


def _fmt(x, digits: int = 3) -> str:
    """A number for a warning's text (the report's own formatting is modelgen.report's)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "unbounded"
    return f"{x:.{digits}g}"


# -- the nonlinear observability codistribution ---------------------------------------------------

def _input_dynamics(spec: ModelSpec, dm: symbolic.DiscreteModel) -> ca.SX:
    """``dw/dt`` of the input states, in SI, as a function of the symbols of ``dm``."""
    if not spec.input_states:
        return ca.SX(0, 1)
    S = ca.DM(symbolic.state_scales(spec)) if dm.scaled else ca.DM.ones(spec.n_x)
    X = S * dm.z
    sym = {q.name: X[i] for i, q in enumerate(spec.estimator_states)}
    sym.update({q.name: dm.w[i] for i, q in enumerate(spec.input_states)})
    sym.update({q.name: dm.u[i] for i, q in enumerate(spec.inputs)})
    sym.update({c.name: dm.p[i] for i, c in enumerate(spec.constants)})
    g = spec.input_dynamics(Symbols(sym))
    return ca.vertcat(*[g[q.name] for q in spec.input_states])


@functools.lru_cache(maxsize=16)
def lie_codistribution(spec: ModelSpec, scaled: bool = True) -> ca.Function:
    """The observability codistribution of every measurement as a CasADi function.

    Returns
    -------
    casadi.Function
        ``O(z, w, u, p) -> (n_y * n_x, n_x)``; row ``j * n_x + k`` is ``d L^k h_j / dz``, the
        gradient of the k-th Lie derivative of measurement j (``k = 0 .. n_x - 1``).

    Notes
    -----
    With the augmented state ``zeta = (z, w)`` and drift ``a(zeta, u) = (xdot(z, w, u),
    g(w, u))`` at constant ``u``::

        L^0 h = h,    L^{k+1} h = d(L^k h)/d zeta . a(zeta, u),    O = d(L^k h_j)/dz.

    In scaled coordinates (``scaled=True``) ``z = X / S`` and the outputs are scaled too; the
    rank is the same in SI but its numerical test is not.
    """
    dm = symbolic.discrete_model(spec, scaled=scaled)
    zeta = ca.vertcat(dm.z, dm.w)
    drift = ca.vertcat(dm.xdot, _input_dynamics(spec, dm))
    n = spec.n_x
    L = [dm.h]
    for _ in range(1, n):
        L.append(ca.jtimes(L[-1], zeta, drift))
    rows = [ca.jacobian(L[k][j], dm.z) for j in range(dm.h.shape[0]) for k in range(n)]
    return ca.Function(f"{spec.name}_codistribution", [dm.z, dm.w, dm.u, dm.p],
                       [ca.densify(ca.vertcat(*rows))], ["z", "w", "u", "p"], ["O"])


@functools.lru_cache(maxsize=16)
def _continuous_jacobian(spec: ModelSpec) -> ca.Function:
    """``A(z, w, u, p) = d xdot / dz`` in scaled coordinates (``F = I + T A`` for Euler)."""
    dm = symbolic.discrete_model(spec, scaled=True)
    return ca.Function(f"{spec.name}_A", [dm.z, dm.w, dm.u, dm.p],
                       [ca.densify(ca.jacobian(dm.xdot, dm.z))], ["z", "w", "u", "p"], ["A"])


def codistribution_rows(spec: ModelSpec, est: Estimator) -> list[int]:
    """Rows of :func:`lie_codistribution` that belong to the estimator's measurements."""
    n = spec.n_x
    return [j * n + k for j in symbolic.measurement_indices(spec, est) for k in range(n)]


def rank_summary(M: np.ndarray, equilibrate: bool = True) -> dict:
    """Numerical rank, singular values and condition number of a matrix.

    Parameters
    ----------
    M : (m, n) ndarray
    equilibrate : bool
        Divide every non-zero row by its 2-norm first (does not change the rank; removes the
        arbitrary scale of each output and each Lie-derivative order, 1/s^k).

    Returns
    -------
    dict
        ``rank`` (singular values above ``s_max * max(m, n) * eps``, numpy's default),
        ``singular_values`` (n of them, zero-padded), ``condition_number`` (``s_1 / s_n``; inf
        when rank-deficient in exact arithmetic or when ``m < n``).
    """
    M = np.asarray(M, float)
    m, n = M.shape
    if equilibrate:
        norms = np.linalg.norm(M, axis=1)
        M = M[norms > 0] / norms[norms > 0, None]
    if M.shape[0] == 0:
        return {"rank": 0, "singular_values": [0.0] * n, "condition_number": math.inf}
    s = np.linalg.svd(M, compute_uv=False)
    tol = s[0] * max(m, n) * EPS
    rank = int(np.sum(s > tol))
    s_full = np.zeros(n)
    s_full[:len(s)] = s
    cond = float(s_full[0] / s_full[-1]) if s_full[-1] > 0 else math.inf
    return {"rank": rank, "singular_values": [float(v) for v in s_full], "condition_number": cond}


def in_row_space(M: np.ndarray, i: int) -> bool:
    """Whether coordinate direction ``e_i`` lies in the row space of ``M`` (locally observable)."""
    norms = np.linalg.norm(M, axis=1)
    Me = M[norms > 0] / norms[norms > 0, None]
    if Me.shape[0] == 0:
        return False
    e = np.zeros((1, M.shape[1]))
    e[0, i] = 1.0
    return rank_summary(np.vstack([Me, e]))["rank"] == rank_summary(Me)["rank"]


def _sample_points(spec: ModelSpec, traj: Trajectory, n: int, seed: int):
    """Random points spanning the trajectory's range (parameters 0.5x-1.5x their values)."""
    rng = np.random.default_rng(seed)
    n_s = len(spec.states)

    def box(a):
        lo, hi = a.min(axis=0), a.max(axis=0)
        span = np.where(hi > lo, hi - lo, 1.0)
        return lo - 0.1 * span, hi + 0.1 * span

    zl, zh = box(traj.z[:, :n_s])
    Z = np.empty((n, spec.n_x))
    Z[:, :n_s] = rng.uniform(zl, zh, (n, n_s))
    Z[:, n_s:] = traj.z[0, n_s:] * rng.uniform(0.5, 1.5, (n, spec.n_x - n_s))
    if traj.w.size:
        wl, wh = box(traj.w)
        W = rng.uniform(wl, wh, (n, traj.w.shape[1]))
    else:
        W = np.zeros((n, 0))
    ul, uh = box(traj.u)
    U = rng.uniform(ul, uh, (n, traj.u.shape[1]))
    return Z, W, U


def _eval_codistribution(fn: ca.Function, Z, W, U, p) -> np.ndarray:
    """Evaluate a codistribution function at n points: (n, rows, n_x)."""
    n = Z.shape[0]
    out = np.asarray(fn.map(n)(Z.T, W.T if W.size else np.zeros((0, n)), U.T, p))
    rows = out.shape[0]
    n_x = Z.shape[1]
    return out.reshape(rows, n, n_x).transpose(1, 0, 2)


def nonlinear_observability(spec: ModelSpec, truth: Trajectory, k_from: int, step: int,
                            n_generic: int = 12, seed: int = 7) -> dict:
    """Generic rank, rank drops and the rank along the trajectory, per estimator.

    Parameters
    ----------
    truth : Trajectory
        The nominal trajectory (truth, mapped to the estimator's coordinates).
    k_from, step : int
        Evaluate along the trajectory at samples ``k_from, k_from + step, ...``.
    n_generic : int
        Random points for the generic rank (the rank of the symbolic matrix is attained at almost
        every point; the maximum over the samples is taken).

    Returns
    -------
    dict
        Per estimator name: ``generic_rank``, ``parameters_observable`` (fault -> bool, generic),
        ``special_points`` (list of ``{point, rank}``), ``trajectory`` (``min_rank``,
        ``median_rank``, ``full_rank_fraction``, ``condition_number`` median and ``max``,
        ``t_worst``, ``condition_number_unequilibrated`` median, ``rank_si`` median, ``t``,
        ``ranks`` and ``conditions`` per point).
    """
    O_fn = lie_codistribution(spec, True)
    O_si = lie_codistribution(spec, False)
    p = idf.constant_vector(spec)
    n_s = len(spec.states)
    Zg, Wg, Ug = _sample_points(spec, truth, n_generic, seed)
    Og = _eval_codistribution(O_fn, Zg, Wg, Ug, p)
    ks = np.arange(k_from, truth.n_t, step)
    Ot = _eval_codistribution(O_fn, truth.z[ks], truth.w[ks], truth.u[ks], p)
    scale = np.array(symbolic.state_scales(spec))
    Os = _eval_codistribution(O_si, truth.z[ks] * scale, truth.w[ks], truth.u[ks], p)
    # special points: rest, zero input, each physical state zero (others generic)
    base = int(np.argmax([rank_summary(O)["rank"] for O in Og]))
    specials = []
    z_rest = np.concatenate([np.zeros(n_s), truth.z[0, n_s:]])
    specials.append(("rest (states, input states and inputs zero)", z_rest,
                     np.zeros(Wg.shape[1]), np.zeros(Ug.shape[1])))
    specials.append(("zero input (input and input states zero, states generic)", Zg[base],
                     np.zeros(Wg.shape[1]), np.zeros(Ug.shape[1])))
    for i, q in enumerate(spec.states):
        z = Zg[base].copy()
        z[i] = 0.0
        specials.append((f"{q.name} = 0 (others generic)", z, Wg[base], Ug[base]))
    Zs = np.array([s[1] for s in specials])
    Ws = np.array([s[2] for s in specials]).reshape(len(specials), -1)
    Us = np.array([s[3] for s in specials]).reshape(len(specials), -1)
    Osp = _eval_codistribution(O_fn, Zs, Ws, Us, p)
    out = {}
    for est in spec.bank:
        rows = codistribution_rows(spec, est)
        g_ranks = [rank_summary(O[rows])["rank"] for O in Og]
        gi = int(np.argmax(g_ranks))
        par_obs = {q.fault: in_row_space(Og[gi][rows], n_s + i)
                   for i, q in enumerate(spec.parameters)}
        sp = [{"point": name, "rank": rank_summary(Osp[i][rows])["rank"]}
              for i, (name, *_rest) in enumerate(specials)]
        summ = [rank_summary(O[rows]) for O in Ot]
        raw = [rank_summary(O[rows], equilibrate=False) for O in Ot]
        si = [rank_summary(O[rows], equilibrate=False)["rank"] for O in Os]
        ranks = np.array([s["rank"] for s in summ])
        conds = np.array([s["condition_number"] for s in summ])
        worst = int(np.argmax(np.where(np.isfinite(conds), conds, np.inf)))
        out[est.name] = {
            "generic_rank": int(max(g_ranks)),
            "parameters_observable": par_obs,
            "special_points": sp,
            "trajectory": {
                "min_rank": int(ranks.min()),
                "median_rank": int(np.median(ranks)),
                "full_rank_fraction": float(np.mean(ranks == spec.n_x)),
                "condition_number": float(np.median(conds)),
                "condition_number_max": float(conds.max()),
                "t_worst": float(truth.t[ks[worst]]),
                "condition_number_unequilibrated": float(np.median(
                    [r["condition_number"] for r in raw])),
                "rank_si": int(np.median(si)),
                "t": truth.t[ks], "ranks": ranks, "conditions": conds,
            },
        }
    return out


# -- the frozen linearisation ----------------------------------------------------------------------

def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``[C; C A; ...; C A^(n-1)]`` of a frozen linearisation (python-control's ``obsv``)."""
    blocks = [np.atleast_2d(C)]
    for _ in range(A.shape[0] - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def linearised_observability(spec: ModelSpec, traj: Trajectory, ks: Sequence[int]) -> dict:
    """Rank and singular values of the frozen linearisation at samples ``ks``, per estimator.

    ``A = d xdot / dz`` and ``C = dh / dz`` in scaled coordinates at ``(z, w, u)[k]``; the
    observability matrix is built here and by python-control's ``obsv`` (the reference), both
    ranked after row equilibration; ``pbh_rank`` is ``rank [A; C]``, the PBH test at the
    eigenvalue 0 that the constant parameters put into ``A``.

    Returns
    -------
    dict
        Per estimator: ``points`` (list of ``{t, rank, rank_obsv, pbh_rank,
        singular_values, condition_number}``), ``rank_min``, ``rank_max``, ``rank_obsv_max``,
        ``bound`` (the PBH bound ``min_k rank [A;C]``, an upper bound on the rank).
    """
    import control
    A_fn = _continuous_jacobian(spec)
    c = compiled_model(spec)
    p = idf.constant_vector(spec)
    out = {}
    As, Hs = [], []
    for k in ks:
        w = traj.w[k] if traj.w.size else np.zeros(0)
        As.append(np.asarray(A_fn(traj.z[k], w, traj.u[k], p)))
        Hs.append(np.asarray(c.fns["measure"](traj.z[k], p)[1]))
    for est in spec.bank:
        rows = symbolic.measurement_indices(spec, est)
        pts = []
        for k, A, H in zip(ks, As, Hs):
            C = H[rows]
            mine = rank_summary(observability_matrix(A, C))
            ref = rank_summary(np.asarray(control.obsv(A, C)))
            pts.append({"t": float(traj.t[k]), "rank": mine["rank"], "rank_obsv": ref["rank"],
                        "pbh_rank": rank_summary(np.vstack([A, C]))["rank"],
                        "singular_values": mine["singular_values"],
                        "condition_number": mine["condition_number"]})
        out[est.name] = {"points": pts,
                         "rank_min": min(q["rank"] for q in pts),
                         "rank_max": max(q["rank"] for q in pts),
                         "rank_obsv_max": max(q["rank_obsv"] for q in pts),
                         "bound": min(q["pbh_rank"] for q in pts)}
    return out


# -- Gramians --------------------------------------------------------------------------------------

def empirical_gramians(spec: ModelSpec, traj: Trajectory, k0: int, n: int,
                       epsilon: float = 1e-4) -> np.ndarray:
    """Empirical observability Gramian of the nonlinear discrete model, per measurement.

    The model is simulated from ``z[k0] +- epsilon e_i`` (scaled) for every state ``i`` with the
    trajectory's input; ``W_j = sum_k dy_j[k]' dy_j[k] / (4 epsilon^2)`` with
    ``dy_j[k][i] = y_j(+i)[k] - y_j(-i)[k]`` (scaled outputs), ``k = k0 .. k0 + n - 1``.  It
    converges to the Gramian of the time-varying linearisation as ``epsilon -> 0``.

    Returns
    -------
    (n_y, n_x, n_x) ndarray
    """
    c = compiled_model(spec)
    n_x = spec.n_x
    w0 = traj.w[k0] if traj.w.size else np.zeros(0)
    U = traj.u[k0:k0 + n - 1].T
    sim = c.accumulated("model_step", n - 1, 2)
    meas = c.mapped("measure", n)
    Y = []
    for sign in (+1.0, -1.0):
        cols = []
        for i in range(n_x):
            z0 = traj.z[k0].copy()
            z0[i] += sign * epsilon
            Z, _ = sim(z0, w0, U, c.p)
            Zfull = np.hstack([z0[:, None], np.asarray(Z)])
            yh, _ = meas(Zfull, c.p)
            cols.append(np.asarray(yh))                 # (n_y, n)
        Y.append(np.stack(cols, axis=-1))                # (n_y, n, n_x)
    dY = (Y[0] - Y[1]) / (2 * epsilon)
    return np.einsum("jki,jkl->jil", dY, dY)


def _sliding_windows(cg: idf.ChunkGramians, per_window: int) -> tuple[np.ndarray, np.ndarray]:
    """Gramians of windows of ``per_window`` consecutive chunks, sliding by one chunk.

    Returns ``(k_start (n_w,), W (n_w, n_y, n_x, n_x))``.
    """
    n_c = cg.G.shape[0] - per_window + 1
    out = []
    for c0 in range(max(n_c, 0)):
        sub = idf.ChunkGramians(cg.G[c0:c0 + per_window], cg.Phi_chunk[c0:c0 + per_window],
                                cg.k_start[c0:c0 + per_window], cg.length[c0:c0 + per_window])
        out.append(sub.window())
    return cg.k_start[:max(n_c, 0)], np.array(out)


# -- the report ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReportOptions:
    """What the report simulates and how.  Times in s, command in the truth's unit (deg).

    ``window`` None is one period of the command (else ``duration - window_start``);
    ``sweep_amplitudes`` / ``sweep_omegas`` are the excitation sweep's commands (default: the
    command's amplitude times 0.2, 0.5, 1, 2 and its frequency times 1/3, 1, 2, 4 -- for the
    paper's command 0.1 .. 1 deg and 6 .. 72 rad/s); ``plant`` is the truth's run-time vector
    ``p`` (constants, effects; a scenario's ``[plant]``), default its nominal plant;
    ``noise_std`` overrides sensor noise std (SI) by measurement name, for the Fisher information
    and for the EKF (data and filter alike); ``tuning`` is the bank's tuning as arrays from the
    runtime's configuration parser (default: the tuning the spec declares).
    """

    command: Command = PAPER_COMMAND
    duration: float = 0.5
    window_start: float = 0.05
    window: float | None = None
    short_window: float = 0.05
    chunk: float = 0.005
    rank_step: float = 0.001
    n_linear_points: int = 6
    n_generic: int = 12
    sweep_amplitudes: tuple[float, ...] | None = None
    sweep_omegas: tuple[float, ...] | None = None
    plant: tuple[float, ...] | None = field(default=None, hash=False, compare=False)
    ekf: bool = True
    robustness: bool = True
    robustness_nonlinear: int = 3      # constants whose tolerance is checked nonlinearly
    empirical: bool = True
    epsilon: float = 1e-4
    seed: int = 1
    tuning: Mapping | None = field(default=None, hash=False, compare=False)
    noise_std: Mapping[str, float] | None = field(default=None, hash=False)

    def window_length(self) -> float:
        """The analysis window, s: ``window``, else one period of the command, else ``duration -
        window_start``."""
        period = self.command.period()
        return period if self.window is None and period else (
            self.window if self.window is not None else self.duration - self.window_start)


def _samples(spec: ModelSpec, seconds: float) -> int:
    return int(round(seconds / spec.T))


def _progress(msg: str) -> None:
    if sys.stderr.isatty():
        print(f"  observability: {msg}", file=sys.stderr, flush=True)


SWEEP_AMPLITUDE_FACTORS = (0.2, 0.5, 1.0, 2.0)
SWEEP_OMEGA_FACTORS = (1 / 3, 1.0, 2.0, 4.0)


def _sweep_commands(opts: ReportOptions) -> list[Command]:
    c = opts.command
    amps = (opts.sweep_amplitudes if opts.sweep_amplitudes is not None
            else tuple(c.amplitude * f for f in SWEEP_AMPLITUDE_FACTORS))
    omegas = (opts.sweep_omegas if opts.sweep_omegas is not None
              else tuple(c.omega * f for f in SWEEP_OMEGA_FACTORS))
    out = [Command(c.offset, a, c.omega) for a in amps]
    out += [Command(c.offset, c.amplitude, w) for w in omegas]
    unique = []
    for cmd in out:
        if cmd not in unique:
            unique.append(cmd)
    return unique


def observability_report(spec: ModelSpec, options: ReportOptions | None = None) -> dict:
    """Compute the whole report for ``spec``'s bank.

    Parameters
    ----------
    spec : ModelSpec
    options : ReportOptions, optional

    Returns
    -------
    dict
        JSON-ready apart from numpy arrays under keys starting with ``_`` (used for the figure)
        and infinities (:func:`to_json` turns them into null).  Per estimator (``estimators``):
        ``measurements``, ``nonlinear_rank``, ``linearized_rank``, ``n_states``, ``observable``,
        ``condition_number``, ``gramian_min_singular_value``, ``identifiable``, ``crlb_rel_std``,
        ``ekf_rel_std`` and more; top level ``signature_matrix``, ``isolable_pairs``.

    Raises
    ------
    ModelSpecError
        When the model has no usable truth model or the windows do not fit in the run.
    """
    opts = options or ReportOptions()
    t_start = time.perf_counter()
    ts = idf.truth_spec(spec)
    T = spec.T
    n_run = _samples(spec, opts.duration)
    k0 = _samples(spec, opts.window_start)
    n_w = _samples(spec, opts.window_length())
    if not (0 <= k0 and n_w >= 2 and k0 + n_w <= n_run):
        end = opts.window_start + opts.window_length()
        raise ModelSpecError(f"window: [{opts.window_start}, {end}] s does not fit in the run of "
                             f"{opts.duration} s; lengthen duration or shorten the window")
    noise = idf.noise_levels(spec, opts.noise_std)
    tuning = idf.filter_tuning(spec, opts.tuning)

    _progress("nominal trajectory")
    truth = idf.truth_trajectory(spec, opts.command, opts.duration, ts, p=opts.plant)
    model = idf.model_trajectory(spec, truth)
    F, H = idf.linearisation(spec, model)

    _progress("nonlinear rank")
    nl = nonlinear_observability(spec, truth, k0, max(1, _samples(spec, opts.rank_step)),
                                 opts.n_generic)
    ks_lin = np.linspace(k0, k0 + n_w - 1, opts.n_linear_points).round().astype(int)
    _progress("frozen linearisation")
    lin = linearised_observability(spec, truth, ks_lin)

    _progress("Gramians and Fisher information")
    W_win = idf.window_gramians(F, H, k0, n_w)
    W_run = idf.window_gramians(F, H, 0, n_run)
    W_emp = empirical_gramians(spec, model, k0, n_w, opts.epsilon) if opts.empirical else None
    chunk = max(1, _samples(spec, opts.chunk))
    cg = idf.chunk_gramians(F, H, chunk)
    per = max(1, int(round(opts.short_window / opts.chunk)))
    k_slide, W_slide = _sliding_windows(cg, per)

    input_noise = []
    for q in spec.inputs:
        s = next((x for x in ts.sensors if x.column == q.name), None)
        input_noise.append(s.noise_std if s else 0.0)

    estimators = {}
    fig_series = {}
    for est in spec.bank:
        e_nl = nl[est.name]
        gram = idf.singular_summary(idf.estimator_gramian(spec, est, W_win))
        fim = idf.estimator_gramian(spec, est, W_win, noise)
        crlb = idf.parameter_rel_std(spec, idf.crlb_std(fim))
        crlb_run = idf.parameter_rel_std(spec, idf.crlb_std(idf.estimator_gramian(spec, est, W_run,
                                                                                  noise)))
        slide_smin = np.array([idf.singular_summary(idf.estimator_gramian(spec, est, W))[
            "min_singular_value"] for W in W_slide]) if len(W_slide) else np.zeros(0)
        slide_crlb = [idf.parameter_rel_std(spec, idf.crlb_std(idf.estimator_gramian(
            spec, est, W, noise))) for W in W_slide]
        after = k_slide >= k0
        crlb_short = {q.fault: float(np.median([c[q.fault] for c, a in zip(slide_crlb, after)
                                                if a])) if after.any() else math.inf
                      for q in spec.parameters}
        fig_series[est.name] = (truth.t[k_slide] if len(k_slide) else np.zeros(0), slide_smin)
        # identifiable against this estimator's threshold (a flag that is off: the parameter's)
        own = {q.fault: tuning.threshold_of(q.name, est.name) for q in spec.parameters}
        limit = {q.fault: (own[q.fault] if math.isfinite(own[q.fault])
                           else tuning.threshold[q.name]) / 3 for q in spec.parameters}
        entry = {
            "measurements": list(est.measurements),
            "sensors": [spec.measurement(m).sensor for m in est.measurements],
            "n_states": spec.n_x,
            "nonlinear_rank": e_nl["trajectory"]["min_rank"],
            "nonlinear_rank_generic": e_nl["generic_rank"],
            "nonlinear_rank_si": e_nl["trajectory"]["rank_si"],
            "observable": bool(e_nl["trajectory"]["min_rank"] == spec.n_x
                               and e_nl["generic_rank"] == spec.n_x),
            "generically_observable": e_nl["generic_rank"] == spec.n_x,
            "condition_number": e_nl["trajectory"]["condition_number"],
            "condition_number_max": e_nl["trajectory"]["condition_number_max"],
            "condition_number_t_worst": e_nl["trajectory"]["t_worst"],
            "condition_number_unequilibrated":
                e_nl["trajectory"]["condition_number_unequilibrated"],
            "full_rank_fraction": e_nl["trajectory"]["full_rank_fraction"],
            "parameters_observable": e_nl["parameters_observable"],
            "rank_drops": e_nl["special_points"],
            "linearized_rank": lin[est.name]["rank_max"],
            "linearized_rank_min": lin[est.name]["rank_min"],
            "linearized_rank_obsv": lin[est.name]["rank_obsv_max"],
            "linearized_pbh_bound": lin[est.name]["bound"],
            "linearized_points": lin[est.name]["points"],
            "gramian_min_singular_value": gram["min_singular_value"],
            "gramian_max_singular_value": gram["max_singular_value"],
            "gramian_condition_number": gram["condition_number"],
            "empirical_gramian_min_singular_value": (
                idf.singular_summary(idf.estimator_gramian(spec, est, W_emp))["min_singular_value"]
                if W_emp is not None else None),
            "crlb_rel_std": crlb,
            "crlb_rel_std_run": crlb_run,
            "crlb_rel_std_short_window": crlb_short,
            "identifiable_limit": limit,
            "identifiable": {f: bool(crlb[f] <= limit[f]) for f in crlb},
            "identifiable_short_window": {f: bool(crlb_short[f] <= limit[f]) for f in crlb_short},
        }
        estimators[est.name] = entry

    if opts.ekf:
        _progress("EKF runs")
        for est in spec.bank:
            run = idf.ekf_run(spec, truth, tuning, est, noise, input_noise, opts.seed)
            sp = idf.ekf_spread(spec, run, truth, k0)
            sp_win = idf.ekf_spread(spec, run, truth, k0, k0 + n_w)
            e = estimators[est.name]
            e["ekf_rel_std"] = sp_win["rel_std"]
            e["ekf_rel_bias"] = sp_win["rel_bias"]
            e["ekf_rel_std_predicted"] = sp_win["rel_std_predicted"]
            e["ekf_rel_std_to_end"] = sp["rel_std"]
            e["ekf_diverged"] = sp["diverged"]
            fig_series[est.name] += (truth.t, run["z"][:, len(spec.states):])
    else:
        for e in estimators.values():
            e["ekf_rel_std"] = {q.fault: None for q in spec.parameters}

    robust = None
    if opts.robustness:
        _progress("robustness to constant errors")
        robust = rob.robustness(spec, truth, tuning, k0, n_w,
                                nonlinear_check=opts.robustness_nonlinear)
        for name, r in robust["estimators"].items():
            estimators[name]["sensitivity"] = r["sensitivity"]
            estimators[name]["tolerance"] = r["tolerance"]
            estimators[name]["nominal_bias"] = r["nominal_bias"]

    _progress("excitation sweep")
    sweep = []
    dur_sweep = (k0 + n_w) * T
    for cmd in _sweep_commands(opts):
        tr = idf.truth_trajectory(spec, cmd, dur_sweep, ts, p=opts.plant)
        mt = idf.model_trajectory(spec, tr)
        Fs, Hs = idf.linearisation(spec, mt)
        Ws = idf.window_gramians(Fs, Hs, k0, n_w)
        row = {"command": cmd.as_report_dict(),
               "state_range": [float(tr.z[k0:, 0].min() * spec.states[0].scale),
                               float(tr.z[k0:, 0].max() * spec.states[0].scale)],
               "input_peak": float(np.abs(tr.u[k0:]).max()), "estimators": {}}
        for est in spec.bank:
            g = idf.singular_summary(idf.estimator_gramian(spec, est, Ws))
            crlb = idf.parameter_rel_std(spec, idf.crlb_std(idf.estimator_gramian(spec, est, Ws,
                                                                                  noise)))
            row["estimators"][est.name] = {"gramian_min_singular_value": g["min_singular_value"],
                                           "gramian_condition_number": g["condition_number"],
                                           "crlb_rel_std": crlb}
        sweep.append(row)

    phys = idf.physical_parameters(spec)
    observable_map = {e.name: {q.name: estimators[e.name]["parameters_observable"][q.fault]
                               for q in spec.parameters} for e in spec.bank}
    sig = iso.without_flags(iso.fault_signature_matrix(spec, observable_map), tuning.flags_off)
    isol = iso.isolability(sig)
    warnings = list(isol["warnings"])
    for name, e in estimators.items():
        if not e["generically_observable"]:
            warnings.append(f"{name} is not observable: generic nonlinear rank "
                            f"{e['nonlinear_rank_generic']} of {spec.n_x}")
        elif not e["observable"]:
            warnings.append(f"{name} loses observability along the nominal trajectory: rank "
                            f"{e['nonlinear_rank']} of {spec.n_x} at some points after "
                            f"{opts.window_start} s")
        for f, ok in e["identifiable"].items():
            if not ok:
                warnings.append(f"{f} is practically unidentifiable from {name} "
                                f"({'+'.join(e['measurements'])}): CRLB rel std "
                                f"{_fmt(e['crlb_rel_std'][f])} > {e['identifiable_limit'][f]:.3g}")
        for f, ok in e["identifiable_short_window"].items():
            if e["identifiable"][f] and not ok:
                warnings.append(f"{f} is weak from {name} ({'+'.join(e['measurements'])}) on the "
                                f"filter's time scale: CRLB over {per * chunk * T * 1e3:.0f} ms "
                                f"windows {_fmt(e['crlb_rel_std_short_window'][f])} > "
                                f"{e['identifiable_limit'][f]:.3g}; its EKF estimate is "
                                "noise-driven and leans on the prior")
        for q in spec.parameters:
            f = q.fault
            bias = e.get("ekf_rel_bias", {}).get(f)
            thr = tuning.threshold_of(q.name, name)           # inf: the flag is off
            if bias is not None and math.isfinite(bias) and abs(bias) > thr / 2:
                warnings.append(f"{name}'s fault-free {q.name} estimate is off by "
                                f"{100 * bias:+.3g} % on average (threshold {100 * thr:.3g} %): "
                                "model error or tuning, a false-alarm risk")
        if e.get("ekf_diverged"):
            warnings.append(f"{name}'s EKF diverged in the fault-free run")
    if robust and rob.weakest_warning(robust):
        warnings.append(rob.weakest_warning(robust))

    scale = np.array(symbolic.state_scales(spec))
    report = {
        "format_version": 1,
        "model": spec.name,
        "description": spec.description,
        "truth": ts.name,
        "range_state": {"name": spec.states[0].name, "unit": spec.states[0].unit,
                        "display_unit": spec.states[0].display_unit,
                        "display_factor": spec.states[0].display_factor},
        "T": T,
        "n_states": spec.n_x,
        "state_names": [q.name for q in spec.estimator_states],
        "state_scales": [float(s) for s in scale],
        "command": dict(opts.command.as_report_dict(), unit=ts.command_unit),
        "run_s": n_run * T,
        "window": {"start_s": k0 * T, "length_s": n_w * T, "samples": n_w},
        "short_window_s": per * chunk * T,
        "noise_std": noise,
        "config": tuning.source,
        "thresholds": tuning.threshold,
        "inputs": [{"name": q.name, "sensor": getattr(q, "sensor", "") or None}
                   for q in spec.inputs],
        "input_treatment": ("input states " + ", ".join(q.name for q in spec.input_states)
                            + " augmented with their known dynamics; inputs "
                            + ", ".join(q.name for q in spec.inputs)
                            + " held constant over a sample (zero-order hold)")
        if spec.input_states else ("inputs " + ", ".join(q.name for q in spec.inputs)
                                   + " held constant over a sample (zero-order hold)"),
        "model_vs_truth_rms": {q.name: float(np.sqrt(np.mean(((model.z[:, i] - truth.z[:, i])
                                                              * scale[i]) ** 2)))
                               for i, q in enumerate(spec.states)},
        "estimators": estimators,
        "robustness": {k: robust[k] for k in ("constants", "ranking", "per_constant", "weakest")}
        if robust else None,
        "sweep": sweep,
        "physical_parameters": phys,
        "signature_matrix": sig.as_dict(),
        "isolable_pairs": isol["isolable_pairs"],
        "not_isolable_pairs": isol["not_isolable_pairs"],
        "strongly_isolable_pairs": isol["strongly_isolable_pairs"],
        "detectable": isol["detectable"],
        "isolable": isol["isolable"],
        "warnings": warnings,
        "runtime_s": time.perf_counter() - t_start,
        "_figure": {"series": fig_series, "t": truth.t, "z": truth.z},
    }
    return report


__all__ = ["lie_codistribution", "rank_summary", "in_row_space", "nonlinear_observability",
           "observability_matrix", "linearised_observability", "empirical_gramians",
           "ReportOptions", "observability_report"]
