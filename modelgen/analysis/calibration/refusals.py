"""The refusal rules applied to a fit and their one-line messages: :class:`CalibrationRefused`
for a constant outside, at or (its 95 % interval reaching) the edge of its declared range, for a
constant the recording does not determine, and for a breakdown of the fit's numerics
(non-finite values inside the fit raise :class:`_Breakdown`, which :func:`calibrate` refuses).

The checks of the recordings themselves (length, completeness, excitation) are
:func:`.data._check_data`'s."""

from __future__ import annotations

import numpy as np

from ...errors import ModelSpecError
from ...spec import ModelSpec
from .model import _Model, _bounds
from .options import Options


class CalibrationRefused(ModelSpecError):
    """The data cannot calibrate what was asked (too short, not excited, unknown constant)."""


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
