"""A fault-free run of the bank's estimators from Python, for the spread the filter achieves.

The bank's filter tuning as arrays (:func:`filter_tuning`: the one the spec declares,
:attr:`ModelSpec.tuning`, or arrays the runtime's configuration parser produced -- modelgen
never imports :mod:`runtime` and parses no configuration file), and each estimator's EKF on
noisy synthetic measurements with the same CasADi step functions the C bank is generated from
(:func:`ekf_run`, :func:`ekf_filter`, :func:`ekf_spread`).  Every array is time first.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from ..derive import symbolic
from ..errors import ModelSpecError
from ..spec import Estimator, ModelSpec
from .discrete import compiled_model, constant_vector
from .trajectory import Trajectory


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
    per_estimator: dict = field(default_factory=dict)
    # parameter name -> estimator name -> threshold where the configuration gives one per
    # estimator (``inf``: that estimator raises no flag for the parameter)

    def threshold_of(self, parameter: str, estimator: str) -> float:
        """The threshold of ``estimator``'s flag on ``parameter`` (``inf``: the flag is off)."""
        return float(self.per_estimator.get(parameter, {}).get(estimator,
                                                               self.threshold[parameter]))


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
        per = {p: {e: float(v) for e, v in t.items()}
               for p, t in dict(tuning.get("threshold_per_estimator", {})).items()}
        return FilterTuning(**arr, threshold=dict(tuning["threshold"]),
                            source=str(tuning.get("source", "configuration")),
                            flags_off=tuple(tuning.get("flags_off", ())), per_estimator=per)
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
    per = {}
    for k, v in data.get("residuals", {}).get("threshold", {}).items():
        if isinstance(v, Mapping):          # one threshold per estimator
            per[k] = {e: float(t) for e, t in v.items()}
            finite = [t for t in per[k].values() if math.isfinite(t)]
            thr[k] = min(finite) if finite else math.inf
        else:
            thr[k] = float(v)
    return FilterTuning(q, p0, z0, r_std, lo, hi, thr, source, per_estimator=per)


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
    step = symbolic.ekf_step_function(compiled_model(spec).dm, est, 2 ** len(est.measurements) - 1)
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
