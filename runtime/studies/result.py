"""The ``result.json`` content of one study or one recording (:func:`result_dict`): the verdict,
the flags and their times, the final estimates, the filters' health and the channels, SI with
the paper's units beside."""

from __future__ import annotations

import warnings

import numpy as np

from ..engine.bank import Bank
from ..fdi.residuals import Evaluation
from ..io.scenario import Scenario
from .data import StudyData
from .evaluation import _parameter_columns
from .verdict import data_evidence, flag_diagnosis, held_since, verdict

FINAL_WINDOW_S = 0.05      # final estimates are averaged over this window at the end of a run


def _final_mean(values: np.ndarray, t: np.ndarray, window: float) -> np.ndarray:
    sel = t >= t[-1] - window
    if not np.any(sel):
        return values[-1]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # a diverged estimator is all NaN
        return np.nanmean(values[sel], axis=0)


def _display(manifest_entry: dict, value: float) -> float:
    return value * manifest_entry["display_factor"]


def result_dict(scenario: Scenario | None, bank: Bank, data: StudyData,
                recording: str | None, wall_s: float, fault_start_s: float | None = None) -> dict:
    """The ``result.json`` content of one study (SI, with the paper's units beside).

    ``fault_start_s`` is for a recording (no scenario): when the fault is known to have begun
    (from the test log), so that detection and isolation delays and false alarms are reported
    against it as for a study."""
    ev = data.evaluation
    dm = bank.dmatrix()
    idx, nominal, faults = _parameter_columns(bank)
    states = bank.manifest["states"]
    window = min(FINAL_WINDOW_S, (data.t[-1] - data.t[0]) / 5) if len(data.t) > 1 else 0.0
    final = _final_mean(data.estimates[:, :, idx], data.t, window)       # (n_est, n_p)
    last = data.estimates[-1][:, idx]
    estimates = {e: {faults[j]: float(final[ei, j]) for j in range(len(idx))}
                 for ei, e in enumerate(bank.names)}
    estimates_display = {e: {faults[j]: {"value": _display(states[idx[j]], final[ei, j]),
                                          "unit": states[idx[j]]["display_unit"]}
                             for j in range(len(idx))} for ei, e in enumerate(bank.names)}
    fault_start = scenario.fault_start_s if scenario else fault_start_s
    judged = verdict(bank, data, fault_start)
    rel = (lambda x: None if x is None or fault_start is None else x - fault_start)
    out = {
        "scenario": scenario.name if scenario else None,
        "model": bank.manifest["model"],
        "constants_file": bank.manifest.get("constants_file"),
        "model_file": bank.manifest.get("model_file"),
        "sample_period": bank.manifest.get("sample_period"),   # a period variant's (T, method)
        "expected": scenario.expected() if scenario else None,
        "diagnosis": judged.diagnosis,
        "diagnosis_reason": judged.reason,
        "evidence": data_evidence(bank, data, fault_start),
        "flag_diagnosis": flag_diagnosis(ev),
        "single_fault_diagnosis": ev.diagnosis,
        "diagnoses": _diagnoses(scenario, ev, fault_start),
        "correct": (judged.diagnosis == scenario.expected()) if scenario else None,
        "signature": dm.signature_dict(ev.signature),
        "signature_text": dm.format_row(ev.signature),
        "final_flags": dm.signature_dict(ev.final_flags),
        "exact_match": ev.exact,
        "fault_start_s": fault_start,
        "detection_time_s": rel(ev.first_flag_at) if fault_start is not None and ev.first_flag_at is not None and ev.first_flag_at >= fault_start else None,
        "isolation_time_s": rel(ev.settled_at) if fault_start is not None and ev.settled_at is not None and ev.settled_at >= fault_start else None,
        "first_flag_at_s": ev.first_flag_at,
        "diagnosis_settled_at_s": ev.settled_at,
        "first_alarm": ev.first_alarm,
        "first_alarm_at_s": ev.first_alarm_at,
        "false_alarm": bool(ev.first_flag_at is not None and (fault_start is None or ev.first_flag_at < fault_start)),
        "timeline": [{"t_s": tt, "candidate": c} for tt, c in
                     (ev.sequence["timeline"] if ev.sequence else ev.timeline)],
        "estimates": estimates,
        "estimates_last_sample": {e: {faults[j]: float(last[ei, j]) for j in range(len(idx))}
                                  for ei, e in enumerate(bank.names)},
        "estimates_display": estimates_display,
        "final_window_s": window,
        "nominal": {faults[j]: float(nominal[j]) for j in range(len(idx))},
        "thresholds_rel": {faults[j]: bank.config.residuals.threshold[states[idx[j]]["name"]]
                           for j in range(len(idx))},
        "thresholds_rel_per_estimator": {
            faults[j]: {e: (float(v) if np.isfinite(v) else None)       # None: no flag
                        for e, v in zip(bank.names, bank.threshold_matrix()[j])}
            for j in range(len(idx))},
        "filter_health": {e: {"status": int(data.status[ei]),
                              "diverged": bool(data.status[ei]),
                              "diverged_at_s": float(data.diverged_k[ei] * bank.T) if data.status[ei] else None,
                              "reason": _status_text(int(data.status[ei]), bank.manifest),
                              "live": bool(ev.valid[-1, ei]) if len(ev.valid) else True,
                              "ever_diverged": e in ev.invalid_estimators,
                              "recoveries": _recoveries(data, ei),
                              "recovered_at_s": _recovered_at(data, ei),
                              "missing_samples": {m: int(data.missing[ei, j])
                                                  for j, m in enumerate(bank.measurement_names)}}
                          for ei, e in enumerate(bank.names)},
        "invalid_estimators": ev.invalid_estimators,
        "sensor_channels": judged.sensor_channels,
        "excitation": {"unexcited_fraction": data.excitation.fraction_unexcited()
                       if data.excitation else None,
                       "held": held_since(bank, data) is not None,
                       "held_since_s": held_since(bank, data),
                       "excited_samples_after_warmup": data.excitation.excited_after_warmup
                       if data.excitation else None,
                       "note": "flags keep their values where the inputs do not excite the "
                               "plant"},
        "innovations": {e: judged.innovations[i] for i, e in enumerate(bank.names)},
        "plant": data.plant,
        "recording": recording,
        "samples": data.n_samples,
        "stored_every": data.decimate,
        "config": bank.config.source,
        "wall_time_s": round(wall_s, 4),
    }
    if data.truth is not None:
        names = data.truth_names
        truth_final = {}          # parameters the truth simulates (a nuisance one may not be)
        for j, f in enumerate(faults):
            if states[idx[j]]["name"] in names:
                truth_final[f] = float(data.truth[-1, names.index(states[idx[j]]["name"])])
        out["truth"] = truth_final
        out["truth_display"] = {f: {"value": _display(states[idx[j]], truth_final[f]),
                                    "unit": states[idx[j]]["display_unit"]}
                                for j, f in enumerate(faults) if f in truth_final}
        out["estimate_error_rel"] = {e: {f: estimates[e][f] / truth_final[f] - 1
                                         for f in truth_final} for e in bank.names}
    return out


def _diagnoses(scenario: Scenario | None, ev: Evaluation,
               fault_start: float | None = None) -> list[dict]:
    """The settled diagnoses in order, each with the start of the scenario's fault on that
    target (the first one starting before it) and the isolation delay from it.  Without a
    scenario (a recording), ``fault_start`` -- the time the user knows the fault began -- is the
    start for a diagnosis that settles after it."""
    out = []
    for d in (ev.sequence["diagnoses"] if ev.sequence else []):
        d = dict(d)
        if scenario is None and fault_start is not None:
            after = d["start_s"] >= fault_start - 1e-12
            d["fault_start_s"] = fault_start if after else None
            d["isolation_time_s"] = (d["start_s"] - fault_start) if after else None
        elif scenario is not None:
            starts = [f.start_s for f in scenario.faults
                      if f.target == d["fault"] and f.start_s <= d["start_s"] + 1e-12]
            d["fault_start_s"] = max(starts) if starts else None
            d["isolation_time_s"] = (d["start_s"] - d["fault_start_s"]) if starts else None
        out.append(d)
    return out


def _recoveries(data: StudyData, e: int) -> int:
    """Times estimator ``e`` re-initialised itself after diverging (from its stored estimates:
    a finite row after NaN rows)."""
    ok = np.isfinite(data.estimates[:, e, 0]) if data.estimates.size else np.zeros(0, bool)
    return int(np.count_nonzero(ok[1:] & ~ok[:-1])) if len(ok) > 1 else 0


def _recovered_at(data: StudyData, e: int) -> float | None:
    """When estimator ``e`` last re-initialised itself (its first stored row after NaN rows)."""
    ok = np.isfinite(data.estimates[:, e, 0]) if data.estimates.size else np.zeros(0, bool)
    back = np.flatnonzero(ok[1:] & ~ok[:-1]) + 1 if len(ok) > 1 else np.zeros(0, int)
    return float(data.t[back[-1]]) if back.size else None


def _status_text(status: int, manifest: dict) -> str | None:
    if not status:
        return None
    return ", ".join(name.replace("_", " ") for name, bit in manifest["status_bits"].items()
                     if status & bit)
