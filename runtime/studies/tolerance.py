"""The drift a bank tolerates, simulated: a constant of the plant moved until a flag rises.

The robustness report (the model side's, ``ehafdd observability``) gives each constant's
tolerance from the filter's first-order bias on a noise-free trajectory, averaged over a window:
a figure a campaign can find several times optimistic, because a campaign's flag rises on the
persisted *peak* of a noisy estimate, not on its window mean.  This module checks that figure
the way a campaign would see it: the compiled bank, with the configuration in use (thresholds
per estimator, flags switched off, persistence and warm-up), runs beside the truth on fault-free
runs of the report's operating point whose plant differs from nominal in one constant by a
relative ``d``; the tolerance is the smallest ``|d|``, of either sign, at which some flag's
persisted fault-free peak reaches its threshold in one of the runs (the campaign's own
statistic, :func:`runtime.fdi.detectors.evaluate_run`).

Every run of a check uses the same noise seeds (common random numbers), so the peak ratio is a
deterministic function of ``d``; it is bracketed from the model side's figure and bisected
geometrically.  Nothing here names a constant, sensor or fault of a particular model: the
constants are the report's, the plant's names the truth manifest's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from ..engine.bank import Bank
from ..engine.truth import Truth
from ..fdi.detectors import evaluate_run
from ..fdi.diagnosis import dmatrix_from_manifest
from ..io.campaign_file import combine_drift
from ..errors import ScenarioError
from ..io.detector_config import DetectorConfig
from ..io.scenario import parse_scenario
from .simulate import simulate

SEEDS = (1, 2, 3, 4)          # the runs at each d (one per noise seed)
MAX_REL = 0.5                 # the largest |d| tried: beyond it the constant is called tolerated
RESOLUTION = 1.05             # bisection until hi / lo is below this


@dataclass(frozen=True)
class OperatingPoint:
    """What the fault-free runs simulate: the report's command (truth's unit), duration, and the
    scenario's ``[plant]`` table (the plant the constant is moved on; empty: nominal)."""

    command: tuple[float, float, float]
    duration_s: float
    plant: dict


def bank_with_detectors(model: str, data: dict, source: str) -> tuple[Bank, DetectorConfig]:
    """The bank ``model`` with the configuration ``data`` (a bank file's dict, its
    ``[detectors]`` table included) and those detectors, parsed as a campaign parses them."""
    from ..contract.loader import load_manifest
    from ..io.config import parse_config
    from ..io.detector_config import parse_detectors
    manifest = load_manifest(model)
    data = json.loads(json.dumps(data))
    det_data = data.pop("detectors", None)
    cfg = parse_config(data, manifest, source)
    return Bank(model, cfg), parse_detectors(det_data, manifest, cfg.residuals, source)


def peak_ratio(bank: Bank, truth: Truth, det: DetectorConfig, point: OperatingPoint,
               constant: str, rel: float, seeds=SEEDS) -> dict:
    """The largest persisted fault-free peak over threshold, over the runs and the flags that
    are on, with the plant's ``constant`` moved by ``rel``.

    Returns ``{"ratio", "flag", "seed"}``: ``ratio`` >= 1 means a flag rises in some run
    (``inf`` when the truth or an estimator stops being finite: a run that cannot be trusted).
    """
    thr = bank.config.residuals.threshold_matrix(bank.parameter_names, bank.names)
    cols = dmatrix_from_manifest(bank.manifest).columns      # parameter-major, as the peaks
    thr_cols = thr.reshape(-1)
    plant = combine_drift(point.plant, {constant: {"rel": rel}} if rel else {})
    best = {"ratio": 0.0, "flag": None, "seed": None, "evaluated": False}
    off, amp, omega = point.command
    for seed in seeds:
        sc = parse_scenario({"name": f"tolerance-{constant}", "duration_s": point.duration_s,
                             "seed": int(seed), "model": bank.model,
                             "command": {"offset_deg": off, "amplitude_deg": amp,
                                         "omega_rad_s": omega},
                             "fault": [], **({"plant": plant} if plant else {})},
                            f"tolerance check of {constant}", )
        try:
            data = simulate(sc, bank, truth)
        except FloatingPointError:
            return {"ratio": math.inf, "flag": None, "seed": int(seed), "evaluated": True,
                    "reason": "the simulated plant stops being finite"}
        if np.any(data.status):
            return {"ratio": math.inf, "flag": None, "seed": int(seed), "evaluated": True,
                    "reason": "an estimator diverges"}
        pre = evaluate_run(data, bank, det, None)["peaks"]["threshold"]["pre"]
        for j, v in enumerate(pre):
            if v is None or not math.isfinite(thr_cols[j]):
                continue
            best["evaluated"] = True
            r = float(v) / float(thr_cols[j])
            if r > best["ratio"]:
                best = {"ratio": r, "flag": cols[j], "seed": int(seed), "evaluated": True}
    return best


def _what(r: dict) -> dict:
    """What happens at a change that breaks the bank: the flag that rises, or the reason."""
    return {"flag": r["flag"], **({"reason": r["reason"]} if r.get("reason") else {})}


def drift_tolerance(bank: Bank, truth: Truth, det: DetectorConfig, point: OperatingPoint,
                    constant: str, hint: float | None = None, seeds=SEEDS,
                    max_rel: float = MAX_REL, resolution: float = RESOLUTION) -> dict:
    """The smallest relative change of the plant's ``constant`` (either sign) at which a flag
    of the bank rises on a fault-free run of ``point``.

    Parameters
    ----------
    hint : float, optional
        Where to start the bracket (the model side's tolerance); default 1 %.

    Returns
    -------
    dict
        ``tolerance`` (relative; ``0`` when the plant as given already raises a flag; ``inf``
        when no change up to ``max_rel`` does, ``bounded_below`` then True), ``sign`` (+1 / -1:
        the plant larger or smaller than nominal), ``flag`` (the first to rise there; None with
        ``breaks`` when the bank fails there instead: an estimator diverges),
        ``within`` ([lo, hi] of the bisection), ``per_sign``, ``at_nominal`` (the peak ratio
        with the plant as given), ``runs`` (simulated) and ``seeds``.
    """
    runs = [0]

    def ratio(d):
        runs[0] += len(seeds)
        return peak_ratio(bank, truth, det, point, constant, d, seeds)

    at0 = ratio(0.0)
    out = {"constant": constant, "seeds": [int(s) for s in seeds],
           "duration_s": point.duration_s, "at_nominal": at0["ratio"]}
    if not at0["evaluated"]:
        return {"constant": constant, "duration_s": point.duration_s,
                "skipped": "no flag has a stretch after the warm-up as long as its persistence "
                           f"in runs of {point.duration_s:g} s: run longer"}
    if at0["ratio"] >= 1.0:
        return {**out, "tolerance": 0.0, "sign": None, **_what(at0), "within": [0.0, 0.0],
                "per_sign": {}, "runs": runs[0], "bounded_below": False,
                "at_nominal_reason": at0.get("reason")
                or "a flag rises on the plant as given, before any change"}
    start = min(max(hint if hint and math.isfinite(hint) else 0.01, 1e-4), max_rel)
    per_sign = {}
    for sign in (1.0, -1.0):
        lo, hi = 0.0, start
        r = ratio(sign * hi)
        while r["ratio"] < 1.0 and hi < max_rel:       # bracket: double until a flag rises
            lo, hi = hi, min(2.0 * hi, max_rel)
            r = ratio(sign * hi)
        if r["ratio"] < 1.0:
            per_sign[sign] = {"tolerance": math.inf, "within": [hi, math.inf], "flag": None}
            continue
        what = _what(r)
        while lo == 0.0 or hi / lo > resolution:        # geometric bisection (lo 0: halve)
            mid = 0.5 * hi if lo == 0.0 else math.sqrt(lo * hi)
            rm = ratio(sign * mid)
            if rm["ratio"] >= 1.0:
                hi, what = mid, _what(rm)
            else:
                lo = mid
            if lo == 0.0 and hi < 1e-4:
                break
        per_sign[sign] = {"tolerance": math.sqrt(lo * hi) if lo > 0 else hi,
                          "within": [lo, hi], **what}
    sign = min(per_sign, key=lambda s: per_sign[s]["tolerance"])
    best = per_sign[sign]
    bounded = not math.isfinite(best["tolerance"])
    return {**out, "tolerance": best["tolerance"], "sign": None if bounded else int(sign),
            "flag": best["flag"], "within": best["within"],
            **({"breaks": best["reason"]} if best.get("reason") else {}),
            "per_sign": {("+" if s > 0 else "-"): v for s, v in per_sign.items()},
            "runs": runs[0], "bounded_below": bounded,
            **({"reason": f"no flag rises for a change up to {max_rel:.0%} either way"}
               if bounded else {})}


def check_report(bank: Bank, det: DetectorConfig, point: OperatingPoint, robustness: dict,
                 limit: int | None = None, seeds=SEEDS, progress=None) -> dict:
    """:func:`drift_tolerance` of the report's constants, weakest (model side) first.

    Parameters
    ----------
    robustness : dict
        The report's ``robustness`` section (``per_constant`` in its order, each with
        ``tolerance``).
    limit : int, optional
        Check only this many (default every constant the report covers); a constant skipped
        (the truth cannot move it) does not count.

    Returns
    -------
    dict
        ``{constant: drift_tolerance(...)}`` (the model side compares them with its own
        figures); a constant the truth's plant does not have is ``{"skipped": reason}``.
    """
    truth = Truth(bank.truth_ref)
    known = {c["name"] for c in truth.manifest["constants"]}
    out = {}
    checked = 0
    for c in robustness.get("per_constant", {}):
        if limit is not None and checked >= limit:
            break
        model_side = robustness["per_constant"][c]["tolerance"]
        if c not in known:
            out[c] = {"skipped": f"the truth model {truth.model} has no constant {c}: its plant "
                                 "cannot be moved in it"}
            continue
        if progress:
            progress(c)
        try:
            out[c] = drift_tolerance(bank, truth, det, point, c, hint=model_side, seeds=seeds)
        except ScenarioError as exc:     # e.g. the plant as given, moved out of its range
            out[c] = {"skipped": f"the plant cannot be simulated so: {exc}"}
        checked += "tolerance" in out[c]
    return out


__all__ = ["OperatingPoint", "bank_with_detectors", "check_report", "drift_tolerance", "peak_ratio"]
