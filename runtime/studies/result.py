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
from .verdict import Verdict, data_evidence, flag_diagnosis, held_since, verdict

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
    against it as for a study.

    The content is made of named parts, in this order: what ran (:func:`_identity`), the
    verdict (:func:`_diagnosis`), the flags (:func:`_signature`) and their times
    (:func:`_timing`), the final estimates (:func:`_estimates`), the filters' health
    (:func:`_filter_health`), the channels (:func:`_channels`), the run (:func:`_run`) and,
    for a simulated run, the truth beside the estimates (:func:`_truth`)."""
    fault_start = scenario.fault_start_s if scenario else fault_start_s
    judged = verdict(bank, data, fault_start)
    estimates = _estimates(bank, data)
    out = {**_identity(scenario, bank),
           **_diagnosis(scenario, bank, data, judged, fault_start),
           **_signature(bank, data.evaluation),
           **_timing(data.evaluation, fault_start),
           **estimates,
           **_filter_health(bank, data),
           **_channels(bank, data, judged),
           **_run(bank, data, recording, wall_s)}
    if data.truth is not None:
        out.update(_truth(bank, data, estimates["estimates"]))
    return out


def _identity(scenario: Scenario | None, bank: Bank) -> dict:
    """What ran: the scenario (None: a recording), the bank's model and its variant."""
    return {
        "scenario": scenario.name if scenario else None,
        "model": bank.manifest["model"],
        "constants_file": bank.manifest.get("constants_file"),
        "model_file": bank.manifest.get("model_file"),
        "sample_period": bank.manifest.get("sample_period"),   # a period variant's (T, method)
        "expected": scenario.expected() if scenario else None,
    }


def _diagnosis(scenario: Scenario | None, bank: Bank, data: StudyData, judged: Verdict,
               fault_start: float | None) -> dict:
    """The verdict with its reason and evidence, what the flags alone say, the settled
    diagnoses in order and whether the verdict is the scenario's expected one."""
    ev = data.evaluation
    return {
        "diagnosis": judged.diagnosis,
        "diagnosis_reason": judged.reason,
        "evidence": data_evidence(bank, data, fault_start),
        "flag_diagnosis": flag_diagnosis(ev),
        "single_fault_diagnosis": ev.diagnosis,
        "diagnoses": _diagnoses(scenario, ev, fault_start),
        "correct": (judged.diagnosis == scenario.expected()) if scenario else None,
    }


def _signature(bank: Bank, ev: Evaluation) -> dict:
    """The signature of the diagnosis and the final flags, by D-matrix column."""
    dm = bank.dmatrix()
    return {
        "signature": dm.signature_dict(ev.signature),
        "signature_text": dm.format_row(ev.signature),
        "final_flags": dm.signature_dict(ev.final_flags),
        "exact_match": ev.exact,
    }


def _timing(ev: Evaluation, fault_start: float | None) -> dict:
    """When the flags rose and the diagnosis settled, the delays from the fault's start, the
    first alarm, whether a flag rose before the fault (or without one), and the timeline."""
    return {
        "fault_start_s": fault_start,
        "detection_time_s": _after(ev.first_flag_at, fault_start),
        "isolation_time_s": _after(ev.settled_at, fault_start),
        "first_flag_at_s": ev.first_flag_at,
        "diagnosis_settled_at_s": ev.settled_at,
        "first_alarm": ev.first_alarm,
        "first_alarm_at_s": ev.first_alarm_at,
        "false_alarm": bool(ev.first_flag_at is not None
                            and (fault_start is None or ev.first_flag_at < fault_start)),
        "timeline": [{"t_s": tt, "candidate": c} for tt, c in
                     (ev.sequence["timeline"] if ev.sequence else ev.timeline)],
    }


def _after(t: float | None, fault_start: float | None) -> float | None:
    """``t - fault_start`` for a time at or after the fault's start; else None."""
    if fault_start is not None and t is not None and t >= fault_start:
        return t - fault_start
    return None


def _estimates(bank: Bank, data: StudyData) -> dict:
    """The monitored parameters per estimator: the mean over the final window, the last
    sample, in display units; their nominal values and relative thresholds."""
    idx, nominal, faults = _parameter_columns(bank)
    states = bank.manifest["states"]
    window = min(FINAL_WINDOW_S, (data.t[-1] - data.t[0]) / 5) if len(data.t) > 1 else 0.0
    final = _final_mean(data.estimates[:, :, idx], data.t, window)       # (n_est, n_p)
    last = data.estimates[-1][:, idx]
    return {
        "estimates": {e: {faults[j]: float(final[ei, j]) for j in range(len(idx))}
                      for ei, e in enumerate(bank.names)},
        "estimates_last_sample": {e: {faults[j]: float(last[ei, j]) for j in range(len(idx))}
                                  for ei, e in enumerate(bank.names)},
        "estimates_display": {e: {faults[j]: {"value": _display(states[idx[j]], final[ei, j]),
                                              "unit": states[idx[j]]["display_unit"]}
                                  for j in range(len(idx))} for ei, e in enumerate(bank.names)},
        "final_window_s": window,
        "nominal": {faults[j]: float(nominal[j]) for j in range(len(idx))},
        "thresholds_rel": {faults[j]: bank.config.residuals.threshold[states[idx[j]]["name"]]
                           for j in range(len(idx))},
        "thresholds_rel_per_estimator": {
            faults[j]: {e: (float(v) if np.isfinite(v) else None)       # None: no flag
                        for e, v in zip(bank.names, bank.threshold_matrix()[j])}
            for j in range(len(idx))},
    }


def _filter_health(bank: Bank, data: StudyData) -> dict:
    """Per estimator: divergence, liveness at the end, recoveries and missing samples; and
    the estimators that diverged at some time."""
    ev = data.evaluation
    return {
        "filter_health": {e: _estimator_health(bank, data, ei, e)
                          for ei, e in enumerate(bank.names)},
        "invalid_estimators": ev.invalid_estimators,
    }


def _estimator_health(bank: Bank, data: StudyData, ei: int, e: str) -> dict:
    """The ``filter_health`` entry of estimator ``e`` (number ``ei`` in the bank)."""
    ev = data.evaluation
    status = int(data.status[ei])
    return {"status": status,
            "diverged": bool(data.status[ei]),
            "diverged_at_s": float(data.diverged_k[ei] * bank.T) if data.status[ei] else None,
            "reason": _status_text(status, bank.manifest),
            "live": bool(ev.valid[-1, ei]) if len(ev.valid) else True,
            "ever_diverged": e in ev.invalid_estimators,
            "recoveries": _recoveries(data, ei),
            "recovered_at_s": _recovered_at(data, ei),
            "missing_samples": {m: int(data.missing[ei, j])
                                for j, m in enumerate(bank.measurement_names)}}


def _channels(bank: Bank, data: StudyData, judged: Verdict) -> dict:
    """The sensor channels' report, the excitation of the plant and the innovation
    consistency per estimator."""
    exc = data.excitation
    held = held_since(bank, data)
    return {
        "sensor_channels": judged.sensor_channels,
        "excitation": {"unexcited_fraction": exc.fraction_unexcited() if exc else None,
                       "held": held is not None,
                       "held_since_s": held,
                       "excited_samples_after_warmup": exc.excited_after_warmup
                       if exc else None,
                       "note": "flags keep their values where the inputs do not excite the "
                               "plant"},
        "innovations": {e: judged.innovations[i] for i, e in enumerate(bank.names)},
    }


def _run(bank: Bank, data: StudyData, recording: str | None, wall_s: float) -> dict:
    """The run itself: the simulated plant (None: recorded), the recording's path, the
    samples and how many are stored, the bank configuration and the wall time."""
    return {
        "plant": data.plant,
        "recording": recording,
        "samples": data.n_samples,
        "stored_every": data.decimate,
        "config": bank.config.source,
        "wall_time_s": round(wall_s, 4),
    }


def _truth(bank: Bank, data: StudyData, estimates: dict) -> dict:
    """The truth's final parameters beside the estimates (``estimates``: per estimator, the
    final means) and their relative errors; parameters the truth does not simulate (a
    nuisance one) are left out."""
    idx, _, faults = _parameter_columns(bank)
    states = bank.manifest["states"]
    names = data.truth_names
    truth_final = {}          # parameters the truth simulates (a nuisance one may not be)
    for j, f in enumerate(faults):
        if states[idx[j]]["name"] in names:
            truth_final[f] = float(data.truth[-1, names.index(states[idx[j]]["name"])])
    return {
        "truth": truth_final,
        "truth_display": {f: {"value": _display(states[idx[j]], truth_final[f]),
                              "unit": states[idx[j]]["display_unit"]}
                          for j, f in enumerate(faults) if f in truth_final},
        "estimate_error_rel": {e: {f: estimates[e][f] / truth_final[f] - 1
                                   for f in truth_final} for e in bank.names},
    }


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
