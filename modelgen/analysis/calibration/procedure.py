"""The calibration procedure, :func:`calibrate`: prepare the recordings, start, fit, decide what
the recordings identify, assemble the result, and refuse what docs/calibration.md refuses."""

from __future__ import annotations

import time

import numpy as np

from ...spec import ModelSpec
from .covariance import _select
from .data import Data, _prepare, _Problem
from .model import _bounds, _interval, _model
from .options import Options
from .refusals import (CalibrationRefused, _Breakdown, _breakdown_text, _refuse_implausible,
                       _refuse_undetermined, _require_finite, _too_wide)
from .result import CalibrationResult, _assemble
from .shooting import _fit, _sensitivities
from .start import _equation_error


def calibrate(spec: ModelSpec, recordings: list[Data], fit: list[str] | None = None,
              validation: list[Data] = (),
              options: Options | None = None) -> CalibrationResult:
    """Fit the calibratable constants of ``spec`` to fault-free recordings; the method is
    :mod:`modelgen.analysis.calibration`'s."""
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
                    f"model {spec.name!r} has no constant {name!r}; calibratable: "
                    f"{', '.join(calib) or 'none'}", field="fit")
            if name in held_fixed:
                continue          # the unit's healthy baseline, inside AugmentedParameter.healthy
            if name not in calib:
                raise CalibrationRefused(
                    f"{name!r} is not declared calibratable in model {spec.name!r} "
                    f"(calibratable: {', '.join(calib)}); declare Constant(..., calibrate=(lo, hi))",
                    field="fit")
        candidates = list(dict.fromkeys(fit))
    else:
        candidates = calib
    if not candidates:
        raise CalibrationRefused(f"model {spec.name!r} declares no calibratable constant")
    prep = [_prepare(md, d, opt) for d in recordings]
    vprep = [_prepare(md, d, opt) for d in validation]
    problem = _Problem(spec, md, prep, vprep, recordings, validation, opt)
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return _calibrate_prepared(problem, fit, candidates, t_start)
    except CalibrationRefused:
        raise
    except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
        # the numerics broke down (an SVD that does not converge, a singular matrix, NaN in a
        # bounded least-squares step): the model cannot follow this recording at all
        what = str(exc) if isinstance(exc, _Breakdown) else f"{type(exc).__name__}: {exc}"
        raise CalibrationRefused(_breakdown_text(spec, problem.where, what)) from None


def _calibrate_prepared(problem: _Problem, fit: list[str] | None, candidates: list[str],
                        t_start: float) -> CalibrationResult:
    """The numerics of :func:`calibrate` on prepared recordings, fitting ``candidates`` (``fit``:
    the constants the user asked, or None); the refusal rules of docs/calibration.md applied to
    the fit's own results."""
    spec, md, prep, opt = problem.spec, problem.md, problem.prep, problem.opt
    Phi = problem.Phi
    for d in prep + problem.vprep:
        M = d.U.shape[1] // d.N
        Phi.setdefault((M, d.h, d.sub), _interval(md, M, d.h, d.sub))
    nominal = np.array([c.value for c in spec.constants]) / md.const_scales
    bounds = _bounds(spec)
    where = problem.where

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
    res = _assemble(problem, sol, sens, free, held_info, ee_note, t_start)
    _require_finite("standard deviations", *[(f["std"], f["std_gauss_newton"])
                                              for f in res.fitted.values()])
    # the same two rules on the reported (honest) intervals
    _refuse_implausible(spec, md, where, sol.q, free,
                        {n: f["std"] for n, f in res.fitted.items()}, opt)
    wide = [dict(w, limit=opt.max_interval_of_range) for w in _too_wide(spec, res.fitted, opt)]
    if wide:
        _refuse_undetermined(spec, md, where, wide, bool(fit))
    return res
