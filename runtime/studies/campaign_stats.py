"""The campaign's statistics: detection, isolation, false alarms, confusion, ROC and design.

A pure function of the run records (in run order), the bank and its detectors: the same bytes on
any executor.  Proportions carry Wilson intervals and rates Poisson upper bounds (scipy.stats).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import tomli_w

from ..engine.bank import Bank
from ..fdi.design import (ceil_significant, design_detectors, predicted_rate, sorted_peaks,
                          tail_fit)
from ..fdi.diagnosis import NONE, UNKNOWN
from ..fdi.stats import poisson_upper, wilson_interval
from ..io.campaign_file import Campaign, unit_plant
from ..io.detector_config import ALL_TESTS, TEST_TITLES, TESTS, DetectorConfig


def _r(x, nd: int = 7):
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _sig(x, n: int = 6):
    return None if x is None or not math.isfinite(x) else float(f"{x:.{n}g}")


def _delays(values: list[float]) -> dict:
    if not values:
        return {"n": 0, "median_s": None, "p95_s": None, "max_s": None}
    a = np.array(values, dtype=float)
    med, p95 = np.percentile(a, [50, 95])
    return {"n": len(values), "median_s": _r(med), "p95_s": _r(p95), "max_s": _r(a.max())}


def _prop(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "p": _r(k / n, 6) if n else None, "ci95": [_r(lo, 6), _r(hi, 6)]
            if n else None}


def _stretch_s(rec: dict, duration: float, warmup: float) -> float:
    """Fault-free operating time of a run after the warm-up: all of it, or up to the fault."""
    end = duration if rec["start_s"] is None else rec["start_s"]
    return max(0.0, end - warmup)


def _class_stats(recs: list[dict], test: str) -> dict:
    faulty = [r for r in recs if r["target"] is not None]
    out = {"runs": len(recs)}
    if not faulty:
        clean = sum(1 for r in recs if r["tests"][test]["diagnosis"] == NONE
                    and not r["tests"][test]["false_alarm"])
        out.update({"clean": _prop(clean, len(recs)),
                    "false_alarm_runs": sum(1 for r in recs if r["tests"][test]["false_alarm"])})
        return out
    det, iso, alarm, fa, dd, di = 0, 0, 0, 0, [], []
    for r in faulty:
        v = r["tests"][test]
        s = r["start_s"]
        if v["detect_at_s"] is not None:
            det += 1
            dd.append(v["detect_at_s"] - s)
        if v["diagnosis"] == r["expected"]:
            iso += 1
            if v["settled_at_s"] is not None and v["settled_at_s"] >= s - 1e-12:
                di.append(v["settled_at_s"] - s)
        if v["alarm"] == r["expected"]:
            alarm += 1
        if v["false_alarm"]:
            fa += 1
    n = len(faulty)
    out.update({"detection": _prop(det, n), "isolation": _prop(iso, n),
                "first_alarm_correct": _prop(alarm, n), "false_alarm_before_fault": fa,
                "detection_delay": _delays(dd), "isolation_delay": _delays(di)})
    return out


def no_fault_free_time(duration: float, warmup: float) -> str:
    """Why a campaign without fault-free operating time has no false-alarm rate."""
    return (f"no fault-free time: no evaluated run has fault-free operation after the {warmup} s "
            f"warm-up (runs of {duration} s: no fault-free run was evaluated, and every fault "
            "starts before the warm-up ends, or the runs are no longer than it), so the "
            "false-alarm rate is unknown; add [fault_free] runs, run longer, or start the faults "
            "later")


NO_FAULTY_RUNS = ("no faulty runs: the campaign has no [[fault]] class with an evaluated run, so "
                  "detection and isolation are unknown")


def _false_alarms(recs: list[dict], test: str, duration: float, warmup: float) -> dict:
    def block(rs):
        hours = sum(_stretch_s(r, duration, warmup) for r in rs) / 3600.0
        k = sum(1 for r in rs if r["tests"][test]["false_alarm"])
        out = {"runs": len(rs), "false_alarms": k, "hours": _sig(hours),
               "per_hour": _sig(k / hours) if hours > 0 else None,
               "upper95_per_hour": _sig(poisson_upper(k, hours)) if hours > 0 else None}
        if not hours > 0:
            out["reason"] = no_fault_free_time(duration, warmup)
        return out
    out = block(recs)
    out["fault_free_runs_only"] = block([r for r in recs if r["target"] is None])
    return out


def _confusion(recs: list[dict], test: str, classes: list[str], labels: list[str]) -> dict:
    counts = {c: {lab: 0 for lab in labels} for c in classes}
    for r in recs:
        d = r["tests"][test]["diagnosis"]
        counts[r["expected"]][d if d in counts[r["expected"]] else UNKNOWN] += 1
    return {"true": classes, "diagnosis": labels,
            "counts": [[counts[c][lab] for lab in labels] for c in classes]}


def roc_scales() -> list[float]:
    """Threshold multipliers of the ROC sweep: 2^(i/8), i = -36 .. 36 (1 exactly in the middle)."""
    return [2.0 ** (i / 8) for i in range(-36, 37)]


def _peak_matrix(recs: list[dict], test: str, which: str, n_cols: int) -> np.ndarray:
    """(n_runs, n_cols) persisted peaks (-inf: none); (0, n_cols) for no run."""
    rows = [[-np.inf if v is None else v for v in r["peaks"][test][which]] for r in recs]
    return np.array(rows, dtype=float).reshape(len(recs), n_cols)


def _roc(recs: list[dict], test: str, h: np.ndarray, hours: float, classes: list[str]) -> dict:
    """P(detect) and false alarms per hour over a common scale of the test's thresholds.

    ``false_alarms_per_hour`` counts the fault-free stretches whose peak exceeds the scaled
    thresholds; ``predicted_false_alarms_per_hour`` adds up each flag's tail model
    (:func:`runtime.fdi.detectors.predicted_rate`), which resolves rates below one per campaign.
    """
    faulty = [r for r in recs if r["target"] is not None]
    post = _peak_matrix(faulty, test, "post", len(h))
    pre = _peak_matrix(recs, test, "pre", len(h))
    cols = [[None if not np.isfinite(v) else float(v) for v in pre[:, j]]
            for j in range(pre.shape[1])]
    fits = [tail_fit(c, hours) if hours > 0 else None for c in cols]
    ranked = [sorted_peaks(c) for c in cols]
    cls = np.array([r["expected"] for r in faulty])
    scales = roc_scales()
    pd, fa, pfa, by = [], [], [], {c: [] for c in classes if c != NONE}
    for lam in scales:
        hit = (post > lam * h).any(axis=1) if len(faulty) else np.zeros(0, bool)
        pd.append(_r(hit.mean(), 6) if len(faulty) else None)
        for c in by:
            sel = cls == c
            by[c].append(_r(hit[sel].mean(), 6) if sel.any() else None)
        k = int((pre > lam * h).any(axis=1).sum())
        fa.append(_sig(k / hours) if hours > 0 else None)
        pfa.append(_sig(sum(predicted_rate(c, hours, f, lam * hj)
                            for c, f, hj in zip(ranked, fits, h))) if hours > 0 else None)
    out = {"scale": [_r(s, 9) for s in scales], "p_detect": pd, "p_detect_by_class": by,
           "false_alarms_per_hour": fa, "predicted_false_alarms_per_hour": pfa}
    reasons = ([NO_FAULTY_RUNS] if not faulty else []) + (
        ["no fault-free time: false alarms per hour are unknown"] if not hours > 0 else [])
    if reasons:
        out["reason"] = "; ".join(reasons)
    return out


def _test_thresholds(bank: Bank, det: DetectorConfig, xdm) -> dict[str, np.ndarray]:
    rc = bank.config.residuals
    dm = xdm.base
    n_e = len(dm.estimators)
    thr = {"threshold": rc.threshold_matrix(dm.parameters, dm.estimators).reshape(-1)}
    if not rc.per_estimator:
        thr["threshold"] = np.repeat([rc.threshold[p] for p in dm.parameters], n_e).astype(float)
    for t in ("cusum", "glr", "nis"):
        thr[t] = det.test(t).threshold.astype(float)
    return thr


def summarize(camp: Campaign, recs: list[dict], bank: Bank, det: DetectorConfig,
              ident: str) -> dict:
    """The campaign's statistics from its records (in run order); deterministic."""
    xdm = bank.extended_dmatrix()
    dm = xdm.base
    rc = bank.config.residuals
    errors = [r for r in recs if r.get("error")]
    good = [r for r in recs if not r.get("error")]
    seen = sorted({r["expected"] for r in good} - {NONE, *dm.faults})
    order = [NONE] + list(dm.faults) + seen          # targets outside the D-matrix (e.g. inputs)
    classes = [c for c in order if any(r["expected"] == c for r in good)]
    labels = [NONE] + list(dm.faults) + [UNKNOWN]
    npc = xdm.n_parameter_columns
    columns = {"threshold": list(xdm.columns[:npc]), "cusum": list(xdm.columns[:npc]),
               "glr": list(xdm.columns[:npc]), "nis": list(xdm.columns[npc:])}
    thr = _test_thresholds(bank, det, xdm)
    hours = sum(_stretch_s(r, camp.duration_s, rc.warmup_s) for r in good) / 3600.0

    def block(rs):
        out = {}
        for test in ALL_TESTS:
            by_class = {c: _class_stats([r for r in rs if r["expected"] == c], test)
                        for c in classes if any(r["expected"] == c for r in rs)}
            groups = {}
            for g in camp.groups:
                sel = [r for r in rs if r["group"] == g.name]
                if sel:
                    groups[g.name] = _class_stats(sel, test)
            faulty = [r for r in rs if r["target"] is not None]
            out[test] = {"all_faults": _class_stats(faulty, test) if faulty else None,
                         "classes": by_class, "groups": groups,
                         "false_alarms": _false_alarms(rs, test, camp.duration_s, rc.warmup_s),
                         "confusion": _confusion(rs, test, [c for c in classes
                                                            if any(r["expected"] == c for r in rs)],
                                                 labels)}
        return out

    stats = block(good)
    subsets = {}
    for name in sorted({g.subset for g in camp.groups if g.subset}):
        rs = [r for r in good if r["subset"] == name or r["target"] is None]
        subsets[name] = {"groups": [g.name for g in camp.groups if g.subset == name],
                         "tests": block(rs)}
    roc = {t: {"thresholds": dict(zip(columns[t], [_sig(v, 9) for v in thr[t]])),
               **_roc(good, t, thr[t], hours, classes), "png": f"roc-{t}.png"} for t in TESTS}
    # threshold design from every fault-free stretch (fault-free runs and the time before faults)
    peaks = {t: [r["peaks"][t]["pre"] for r in good] for t in TESTS}
    design_reason = {}
    if not hours > 0:
        design_reason = {t: no_fault_free_time(camp.duration_s, rc.warmup_s) for t in TESTS}
    else:
        for t in TESTS:
            if not any(v is not None for p in peaks[t] for v in p):
                design_reason[t] = (f"no fault-free stretch after the {rc.warmup_s} s warm-up is "
                                    "as long as the test's persistence (or window): no peak to "
                                    "design from; run longer")
    designable = tuple(t for t in TESTS if t not in design_reason)
    design = design_detectors({t: tuple(columns[t]) for t in designable}, peaks, hours,
                              camp.target_false_alarms_per_hour, thr) if designable else {}
    faulty = [r for r in good if r["target"] is not None]
    design_out = {}
    for t, cols in design.items():
        h_new = np.array([ceil_significant(cols[c]["threshold"]) for c in columns[t]])
        if t == "threshold" and rc.per_estimator:   # one threshold per flag; off stays off
            h_new = np.where(np.isfinite(thr[t]), h_new, np.inf)
        elif t == "threshold":                  # the paper's test: one threshold per parameter
            n_e = len(dm.estimators)
            per_p = h_new.reshape(len(dm.parameters), n_e).max(axis=1)
            h_new = np.repeat(per_p, n_e)
        post = _peak_matrix(faulty, t, "post", len(h_new))
        pre = _peak_matrix(good, t, "pre", len(h_new))
        k_fa = int((pre > h_new).any(axis=1).sum())
        rates = [cols[c]["predicted_per_hour_in_use"] for c in columns[t]]
        in_use = None if None in rates else sum(rates)     # a flag without data: unknown
        design_out[t] = {
            "columns": {c: {"threshold": _sig(float(h_new[j]), 9),
                            "method": cols[c]["method"],
                            "empirical_per_hour": _sig(cols[c]["empirical_per_hour"]),
                            "upper95_per_hour": _sig(cols[c]["upper95_per_hour"]),
                            "predicted_per_hour_in_use": _sig(
                                cols[c]["predicted_per_hour_in_use"])}
                        for j, c in enumerate(columns[t])},
            "p_detect": _r(float((post > h_new).any(axis=1).mean()), 6) if faulty else None,
            "p_detect_in_use": _r(float((post > thr[t]).any(axis=1).mean()), 6) if faulty else None,
            "false_alarms": k_fa,
            "false_alarms_per_hour": _sig(k_fa / hours) if hours > 0 else None,
            "predicted_false_alarms_per_hour_in_use": _sig(in_use)}
    if "threshold" in design_out and rc.per_estimator:
        n_e = len(dm.estimators)
        design_out["threshold"]["per_estimator"] = {
            p: {e: design_out["threshold"]["columns"][f"{dm.flags[i]}{k + 1}"]["threshold"]
                for k, e in enumerate(dm.estimators)} for i, p in enumerate(dm.parameters)}
    elif "threshold" in design_out:
        design_out["threshold"]["per_parameter"] = {
            p: design_out["threshold"]["columns"][f"{dm.flags[i]}1"]["threshold"]
            for i, p in enumerate(dm.parameters)}
    xd = {"columns": list(xdm.columns),
          "rows": {f: [int(v) for v in xdm.matrix[i]] for i, f in enumerate(dm.faults)}}
    verdicts = {}
    for name, blk in [("all", stats)] + [(k, v["tests"]) for k, v in subsets.items()]:
        verdicts[name] = {}
        for test in ALL_TESTS:
            a = blk[test]["all_faults"]
            fa = blk[test]["false_alarms"]
            iso = a["isolation"]["p"] if a else None
            known_fa = fa["hours"] is not None and fa["hours"] > 0
            v = {"correct_isolation": iso,
                 "correct_isolation_ci95": a["isolation"]["ci95"] if a else None,
                 "false_alarms": fa["false_alarms"] if known_fa else None,
                 "fault_free_hours": fa["hours"],
                 "meets_99_percent_and_no_false_alarm":
                     bool(iso is not None and iso >= 0.99 and known_fa
                          and fa["false_alarms"] == 0)}
            reasons = ([NO_FAULTY_RUNS] if a is None else []) + (
                [fa["reason"]] if not known_fa else [])
            if reasons:                      # no evidence is not a result: say which is missing
                v["reason"] = "; ".join(reasons)
            verdicts[name][test] = v
    return {
        "campaign": camp.name, "description": camp.description,
        "campaign_file": Path(camp.source).name, "sha256": ident,
        "model": bank.manifest["model"], "constants_file": bank.manifest.get("constants_file"),
        "model_file": bank.manifest.get("model_file"),
        "sample_period": bank.manifest.get("sample_period"),
        "bank_config": Path(bank.config.source).name if bank.config.source else None,
        "seed": camp.seed, "duration_s": camp.duration_s,
        "runs": {"total": len(recs), "fault_free": sum(1 for r in good if r["target"] is None),
                 "faulty": len(faulty), "failed": len(errors)},
        "failed_runs": [{"run": r["run"], "error": r["error"]} for r in errors],
        "groups": _group_runs(camp, recs),
        "fault_free_hours": _sig(hours),
        "target_false_alarms_per_hour": camp.target_false_alarms_per_hour,
        "tests": {t: {"title": TEST_TITLES[t], "columns": columns.get(t),
                      "thresholds": dict(zip(columns[t], [_sig(v, 9) for v in thr[t]]))
                      if t in thr else None} for t in ALL_TESTS},
        "combine": list(det.combine),
        "detector_settings": {"period_s": det.period_s, "scale": det.scale,
                              "cusum": {"drift": det.cusum.drift,
                                        "persistence_s": det.cusum.persistence_s},
                              "glr": {"window_s": det.glr.window_s,
                                      "persistence_s": det.glr.persistence_s},
                              "nis": {"window_s": det.nis.window_s,
                                      "persistence_s": det.nis.persistence_s},
                              "threshold": {"persistence_s": rc.persistence_s,
                                            "settle_s": rc.settle_s, "warmup_s": rc.warmup_s}},
        "dmatrix": xd,
        "verdict": verdicts,
        "statistics": stats,
        "subsets": subsets,
        "roc": roc,
        "design": design_out,
        "design_reason": design_reason,
    }


def _group_runs(camp: Campaign, recs: list[dict]) -> dict:
    """Per group of the campaign file: runs planned, evaluated and failed (a group whose every
    run failed is reported here, with a reason, since its statistics have no run)."""
    out = {}
    for g in camp.groups:
        rs = [r for r in recs if r["group"] == g.name]
        bad = sum(1 for r in rs if r.get("error"))
        out[g.name] = {"target": g.target, "runs": len(rs), "evaluated": len(rs) - bad,
                       "failed": bad}
        if rs and bad == len(rs):
            out[g.name]["reason"] = (f"every run of {g.name!r} failed (see failed_runs): it has "
                                     "no statistics")
    return out


def designed_config_toml(summary: dict, bank_data: dict, bank_source: str) -> str:
    """The bank configuration with the designed thresholds written into it."""
    data = json.loads(json.dumps(bank_data))
    design = summary["design"]
    if not design:
        why = sorted(set(summary.get("design_reason", {}).values())) or ["no fault-free time"]
        return (f"# {summary['campaign']}: nothing could be designed, so this file holds no "
                "configuration.\n" + "".join(f"# Why: {w}.\n" for w in why))
    data.setdefault("residuals", {})
    if "threshold" in design and "per_estimator" in design["threshold"]:
        data["residuals"]["threshold"] = {       # None in the summary: the flag is off (inf)
            p: {e: (math.inf if v is None else v) for e, v in per.items()}
            for p, per in design["threshold"]["per_estimator"].items()}
    elif "threshold" in design:
        data["residuals"]["threshold"] = dict(design["threshold"]["per_parameter"])
    st = summary["detector_settings"]
    dets = {"period_s": st["period_s"], "combine": summary["combine"],
            "nominal_false_alarms_per_hour": summary["target_false_alarms_per_hour"],
            "scale": dict(st["scale"])}
    extra = {"cusum": {"drift": st["cusum"]["drift"]}, "glr": {"window_s": st["glr"]["window_s"]},
             "nis": {"window_s": st["nis"]["window_s"]}}
    for t in ("cusum", "glr", "nis"):
        thr = ({c: v["threshold"] for c, v in design[t]["columns"].items()} if t in design
               else dict(summary["tests"][t]["thresholds"]))        # not designed: kept
        dets[t] = {**extra[t], "persistence_s": st[t]["persistence_s"], "threshold": thr}
    data["detectors"] = dets
    head = (f"# Bank configuration designed by `ehafdd campaign` ({summary['campaign']}, "
            f"sha256 {summary['sha256'][:12]})\n"
            f"# from {Path(bank_source).name}: thresholds for "
            f"{summary['target_false_alarms_per_hour']} false alarm(s) per hour per test, from "
            f"{summary['fault_free_hours']} h of fault-free operation.\n"
            "# [detectors] is read by `ehafdd campaign` (bank = \"this file\").\n"
            + "".join(f"# {t}: not designed ({w}); the thresholds in use are kept\n"
                      for t, w in summary.get("design_reason", {}).items()))
    return head + tomli_w.dumps(data)


# -- fleets ---------------------------------------------------------------------------------------

FLEET_TESTS = ("threshold", "combined")


def _run_rel(rec: dict, name: str) -> float | None:
    """The run's relative difference of a plant constant from the model's (None: not drawn)."""
    v = (rec.get("plant") or {}).get(name)
    return v["rel"] if isinstance(v, dict) else None


def _fleet_tests(rs: list[dict], duration: float, warmup: float, bound: bool = False) -> dict:
    """Per test of ``FLEET_TESTS``: correct isolation of the faulty runs of ``rs`` and false
    alarms in their fault-free hours (``bound``: with the 95 % upper bound per hour)."""
    hours = sum(_stretch_s(r, duration, warmup) for r in rs) / 3600.0
    faulty = [r for r in rs if r["target"] is not None]
    out = {}
    for test in FLEET_TESTS:
        iso = sum(1 for r in faulty if r["tests"][test]["diagnosis"] == r["expected"])
        fa = sum(1 for r in rs if r["tests"][test]["false_alarm"])
        out[test] = {"faulty_runs": len(faulty),
                     "correct_isolation": _r(iso / len(faulty)) if faulty else None,
                     "false_alarms": fa, "fault_free_hours": _sig(hours)}
        if bound:
            out[test]["upper95_per_hour"] = (_sig(poisson_upper(fa, hours)) if hours > 0
                                             else None)
    return out


def fleet_summary(camp: Campaign, recs: list[dict], calibrations: dict, warmup: float) -> dict:
    """Per unit of a fleet and overall: correct isolation of the faulty runs and false alarms of
    the fault-free time, for the paper's test and the combined one; the units' drawn plants and
    what their calibration found; and, per drawn relative constant, the runs' errors beside
    their outcome (what the figure plots: which constant causes the misses)."""
    good = [r for r in recs if not r.get("error")]
    units = {}
    for u in range(camp.units):
        rs = [r for r in good if r.get("unit") == u]
        entry = {"runs": len(rs), "plant": unit_plant(camp, u) or None,
                 "calibration": calibrations.get(u)}
        entry.update(_fleet_tests(rs, camp.duration_s, warmup))
        units[str(u)] = entry
    names = sorted({k for r in good for k, v in (r.get("plant") or {}).items()
                    if isinstance(v, dict)})
    points = {n: [[_r(_run_rel(r, n)), r["target"] is None,
                   bool(r["tests"]["threshold"]["false_alarm"]),
                   r["target"] is not None and r["tests"]["threshold"]["diagnosis"] == r["expected"]]
                  for r in good] for n in names}
    worst = sorted(units.items(), key=lambda kv: (-kv[1]["threshold"]["false_alarms"],
                                                  kv[1]["threshold"]["correct_isolation"] or 0))
    refused = [u for u in range(camp.units)
               if calibrations.get(u) is not None and not calibrations[u].get("accepted", True)]
    out = {"units": units, "relative_constants": names,
           "points_columns": ["rel_error", "fault_free", "false_alarm", "correct_isolation"],
           "points": points, "calibrated": bool(calibrations),
           "worst_units": [u for u, _ in worst[:5]], "refused_units": [str(u) for u in refused]}
    if refused:                  # the fleet a bank for calibrated units serves: the others
        rs = [r for r in good if r.get("unit") not in refused]
        out["calibrated_units"] = {"units": camp.units - len(refused), "runs": len(rs),
                                   **_fleet_tests(rs, camp.duration_s, warmup, bound=True)}
    return out
