"""The result of a calibration (:class:`CalibrationResult`) and its assembly from the fit: the
fitted constants with their honest (sandwich) intervals, the held ones with the reason, the
symmetries, the checks per recording and channel, and the method's record."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ...spec import ModelSpec
from .checks import _channel_stats, _warnings
from .covariance import _Covariance, _sandwich
from .data import Data, _Prepared, _Problem
from .model import _Model, _bounds
from .shooting import _fit, _Solution
from .symmetries import _svd_over_constants, _symmetries


@dataclass
class CalibrationResult:
    """Everything the report, constants.toml and the CLI need (SI).

    Attributes
    ----------
    model : str
        The model's name.
    fitted : dict
        Per fitted constant, in the order of the spec: ``value``, ``std`` (the sandwich's),
        ``interval95``, ``nominal``, ``unit``, ``change_rel`` (None for a zero nominal),
        ``std_gauss_newton``, ``inflation`` (``std / std_gauss_newton``), ``at_bound``,
        ``bounds``.
    held : dict
        Per held constant: ``value``, ``unit``, ``why``.
    correlation : dict
        ``names`` (the fitted constants) and ``matrix`` of their correlation.
    symmetries : list of dict
        What the data cannot separate: ``constants``, ``cosine`` or ``sigma_rel``,
        ``direction``, ``meaning``.
    fit_pct, colour : dict
        Per recording (fit, then validation), per measurement: fit % and the residual's
        coloured / white RMS.
    warnings : list of str
        Why the constants are not accepted as the nominal (none: accepted).
    method : dict
        The method's record (grid, iterations, status, bandwidth, candidates, SVD, ...).
    recordings, validation : list of dict
        ``name``, ``sha256``, ``samples``, ``duration_s`` of each recording.
    traces : dict
        Per recording, the arrays of the figure (not in :meth:`as_json`).
    seconds : float
        Wall time of :func:`calibrate`.
    """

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


#: The name of :class:`CalibrationResult` before the calibration package.
Result = CalibrationResult


def _assemble(problem: _Problem, sol: _Solution, sens, free: list[int], held_info: list[dict],
              ee_note: str, t_start: float) -> CalibrationResult:
    """The result of the fit ``sol``: its constants ``free`` fitted, the others held (``held_info``:
    the candidates the recordings do not resolve), ``sens`` its sensitivities."""
    spec, md, prep, opt = problem.spec, problem.md, problem.prep, problem.opt
    cov = _sandwich(md, prep, sens, free, opt)
    fitted = _fitted(spec, md, sol.q, cov, free)
    held = _held(spec, fitted, held_info)
    # symmetries over every constant the model has
    svd = _svd_over_constants(md, sens)
    symmetries = _symmetries(spec, svd, fitted)
    stats, traces = {}, {}
    for d, Y in zip(prep, sol.Yhat):
        stats[d.name] = _channel_stats(md, d, Y)
        traces[d.name] = _trace(md, d, Y, "fit")
    for d in problem.vprep:
        qv = sol.q
        vsol = _fit(md, [d], problem.Phi, qv, qv, qv, opt)
        stats[d.name] = _channel_stats(md, d, vsol.Yhat[0])
        traces[d.name] = _trace(md, d, vsol.Yhat[0], "validation")
    warnings = _warnings(stats, sol, problem.where, opt)
    method = {"stationarity": {rec: s.stationarity for rec, s in stats.items()},
              "fit_without_noise_pct": {rec: s.fit_without_noise_pct for rec, s in stats.items()},
              "kind": "output error; multiple-shooting Gauss-Newton (Bock) on CasADi "
                      "sensitivities, bounded steps by scipy lsq_linear, Levenberg-Marquardt "
                      "fallback; equation-error start",
              "grid_s": prep[0].h, "samples_per_grid_step": prep[0].sub,
              "node_s": prep[0].h * (prep[0].U.shape[1] // prep[0].N),
              "intervals": [d.N for d in prep], "iterations": sol.iterations,
              "status": sol.status, "solve_s": round(sol.seconds, 3),
              "equation_error": ee_note, "newey_west_bandwidth_grid_steps": cov.bandwidth,
              "candidates": [md.const_names[i] for i in sorted(set(free) | {
                  md.const_names.index(h["name"]) for h in held_info})],
              "svd": svd}
    return CalibrationResult(
        model=spec.name, fitted=fitted, held=held,
        correlation={"names": list(fitted),
                     "matrix": [[float(x) for x in row] for row in cov.correlation]},
        symmetries=symmetries,
        fit_pct={rec: s.fit_pct for rec, s in stats.items()},
        colour={rec: s.colour for rec, s in stats.items()},
        warnings=warnings, method=method,
        recordings=[_recording_entry(d) for d in problem.recordings],
        validation=[_recording_entry(d) for d in problem.validation],
        traces=traces, seconds=time.perf_counter() - t_start)


def _fitted(spec: ModelSpec, md: _Model, q: np.ndarray, cov: _Covariance,
            free: list[int]) -> dict:
    """The fitted constants (SI) with their std, interval, change and bounds (see
    :attr:`CalibrationResult.fitted`)."""
    fitted = {}
    cons = {c.name: c for c in spec.constants}
    std_s, std_gn = cov.std, cov.std_gauss_newton
    for j, i in enumerate(free):
        name = md.const_names[i]
        sc = md.const_scales[i]
        v, s = float(q[i] * sc), float(std_s[j] * sc)
        lo_b, hi_b = _bounds(spec)[name]
        at_bound = bool(min(v - lo_b, hi_b - v) <= 1e-6 * max(abs(sc), 1e-300))
        fitted[name] = {"value": v, "std": s, "interval95": [v - 1.96 * s, v + 1.96 * s],
                        "nominal": cons[name].value, "unit": cons[name].unit,
                        "change_rel": (v / cons[name].value - 1) if cons[name].value else None,
                        "std_gauss_newton": float(std_gn[j] * sc),
                        "inflation": float(std_s[j] / std_gn[j]) if std_gn[j] > 0 else None,
                        "at_bound": at_bound, "bounds": [lo_b, hi_b]}
    return fitted


def _held(spec: ModelSpec, fitted: dict, held_info: list[dict]) -> dict:
    """Every constant not fitted, with its value and why it is held."""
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
    return held


def _recording_entry(d: Data) -> dict:
    """A recording as the result names it."""
    return {"name": d.name, "sha256": d.sha256, "samples": len(d.t),
            "duration_s": float(d.t[-1] - d.t[0])}


def _trace(md, d: _Prepared, Yhat, role) -> dict:
    t = d.t0 + (np.arange(d.Y.shape[1]) + 0.5) * d.h
    return {"t": t, "y": d.Y, "yhat": Yhat, "names": [m.name for m in md.spec.measurements],
            "role": role}
