"""The result of a calibration (:class:`Result`) and its assembly from the fit: the fitted
constants with their honest (sandwich) intervals, the held ones with the reason, the
symmetries, the fit and colour checks per recording and channel, and the method's record."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .covariance import _bartlett_bandwidth, _long_run
from .data import _Prepared
from .model import _bounds
from .shooting import _fit
from .symmetries import _svd_report, _symmetry_text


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
