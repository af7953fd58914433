"""A bank configuration designed from the drift a campaign declares: ``ehafdd design``.

What ``examples/banks/*-drift.toml`` and ``eha-long-runs.toml`` did by hand, from data:

1. **A fault-free draw of the campaign.**  The campaign's plant and ``[plant.drift]`` ranges,
   fleet size and commands, its runs' duration, with every fault removed and another seed (the
   campaign's ``seed + DESIGN_SEED_OFFSET``: other runs, and for a fleet other units drawn from
   the same tolerances), so the campaign itself stays an independent validation.  The filters are the base configuration's; the flags do not change the
   estimates (the compiled loop evaluates them beside the filter), so one draw serves every
   threshold.
2. **A threshold per flag** (estimator x parameter) for the campaign's
   ``target_false_alarms_per_hour``, shared equally by the flags, from their persisted peaks
   (the campaign's threshold design, :func:`runtime.fdi.design.design_threshold`: the empirical
   quantile where the fault-free time resolves the rate, beyond it an exponential tail -- or a
   generalized Pareto one where the peaks show a heavier tail, which the exponential would
   underestimate: E2's beta of ``eha`` in runs of seconds is one).
3. **The flags to keep.**  A flag whose designed threshold is at or above the smallest change
   of its parameter that the campaign's process faults declare cannot see that fault: it is
   switched off (``inf``), the flag of largest threshold / fault first, as long as the D-matrix
   of the flags left still detects and tells apart every fault
   (:func:`runtime.fdi.diagnosis.restrict`); a flag isolation needs stays on and is reported.
4. **The file**: the base configuration with ``[residuals] threshold`` per estimator, a comment
   per flag saying why; and, unless told not to, **the validation**: the campaign itself, faults
   included, run with the designed file -- isolation per class, false alarms and their 95 %
   bound per hour -- and per process fault the smallest change the flags left can isolate
   (first order: every flag of its row past its threshold, an estimate that follows the
   parameter moving by the change).

Not chosen here: parameters to add as nuisance random walks (a model variant, decided on the
model side), and quiet estimators (``ehafdd tune``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
import tomli_w

from ..contract.loader import load_manifest
from ..errors import ConfigError, ScenarioError
from ..fdi.design import ceil_significant, design_threshold
from ..fdi.diagnosis import dmatrix_from_manifest, quiet, restrict
from ..io.atomic import write_json, write_text
from ..io.campaign_file import Campaign, Group
from ..io.config import parse_config
from .campaign import _bank_files, run_campaign

#: The design draw's seed is the campaign's plus this: other runs than the campaign's own.
DESIGN_SEED_OFFSET = 7919
FAULT_FREE = "fault_free"


@dataclasses.dataclass(frozen=True)
class FlagChoice:
    """One flag of the design: its designed threshold and whether it stays on, and why."""

    column: str                     # D-matrix column (``BM3``)
    parameter: str
    estimator: str
    threshold: float                # designed for its share of the false-alarm rate
    method: str                     # empirical, tail, tail_pareto, insufficient or no_data
    peak: float                     # its largest persisted peak in the fault-free draw
    fault_change: float | None      # smallest relative change of its parameter's faults
    on: bool
    why: str

    def as_json(self) -> dict:
        """The flag as ``design.json`` writes it (figures to 4 significant digits)."""
        return {**dataclasses.asdict(self), "threshold": _sig(self.threshold),
                "peak": _sig(self.peak),
                "fault_change": None if self.fault_change is None else _sig(self.fault_change)}


def _sig(v: float, digits: int = 4) -> float:
    return float(f"{v:.{digits}g}") if math.isfinite(v) else v


def smallest_fault_changes(camp: Campaign, manifest) -> dict[str, tuple[float, str]]:
    """Per augmented parameter, the smallest relative change ``|new / nominal - 1|`` its process
    faults take in the campaign's groups, with the group: ``{parameter: (change, group)}``."""
    by_fault = {p.fault: p for p in manifest.parameters if p.fault}
    out: dict[str, tuple[float, str]] = {}
    for g in camp.groups:
        p = by_fault.get(g.target)
        if p is None:
            continue
        r, div = (g.scale, 1.0) if g.scale is not None else (g.value, p.nominal)
        if r is None:
            continue
        if r.choice:                          # {choice = [...]}: the smallest change among them
            moves = [abs(c / div - 1.0) for c in r.choice if c / div != 1.0]
            change = min(moves) if moves else 0.0
        else:
            lo, hi = r.lo / div, r.hi / div
            change = 0.0 if lo <= 1.0 <= hi else min(abs(lo - 1.0), abs(hi - 1.0))
        if change > 0 and (p.name not in out or change < out[p.name][0]):
            out[p.name] = (change, g.name)
    return out


def fault_free_draw(camp: Campaign, runs: int, bank: str,
                    duration_s: float | None = None) -> Campaign:
    """The campaign's fault-free twin: its plants, drift, commands and duration (or
    ``duration_s``), ``runs`` runs without faults, another seed, the bank configuration
    ``bank``."""
    return dataclasses.replace(camp, name=f"{camp.name}-fault-free-draw",
                               seed=camp.seed + DESIGN_SEED_OFFSET, bank=bank,
                               duration_s=camp.duration_s if duration_s is None
                               else float(duration_s),
                               groups=(Group(FAULT_FREE, runs, command=dict(camp.command)),),
                               description=f"fault-free draw of {camp.name} for ehafdd design")


def choose_flags(manifest, rc, designed: np.ndarray, changes: dict,
                 held: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Which flags stay on: ``designed`` (n_params, n_est) thresholds; a flag on a parameter its
    estimator holds fixed (``held``: no random walk, q 0 -- its estimate cannot follow a change,
    so its flag is noise around a frozen value), then a flag at or above its parameter's
    smallest fault change, is switched off, the worst first, while the flags left still
    isolate.  Returns the active mask (n_params, n_est) and ``{(p, e): why}``."""
    plain = dmatrix_from_manifest(manifest)
    dm = quiet(plain, rc.quiet_mask(plain.parameters, plain.estimators))
    active = np.ones(designed.shape, dtype=bool)
    why = {}
    blind = []
    for i, p in enumerate(dm.parameters):
        change = changes.get(p, (None, None))[0]
        for e in range(len(dm.estimators)):
            h = designed[i, e]
            if held is not None and held[i, e]:
                blind.append((math.inf, i, e))
            elif change is None:
                why[i, e] = "kept: no process fault of this parameter in the campaign"
            elif h < change:
                why[i, e] = (f"kept: {_sig(h)} is below the smallest {p} fault "
                             f"({_sig(change)})")
            else:
                blind.append((h / change, i, e))
    for ratio, i, e in sorted(blind, reverse=True):
        trial = active.copy()
        trial[i, e] = False
        frozen = ratio == math.inf
        change = changes.get(dm.parameters[i], (None, None))[0]
        reason = (f"{dm.estimators[e]} holds {dm.parameters[i]} fixed (no random walk): its "
                  "estimate cannot follow a change" if frozen else
                  f"{_sig(designed[i, e])} is at or above the smallest {dm.parameters[i]} "
                  f"fault ({_sig(change)})")
        try:                       # the flags left isolate, with and without the quiet rows
            restrict(plain, trial.reshape(-1))
            restrict(dm, trial.reshape(-1))
        except ValueError as exc:
            why[i, e] = f"kept for isolation: {reason}, but without it {exc}"
            continue
        active = trial
        why[i, e] = f"off: {reason}" + ("" if frozen else ": it could not see it")
    return active, why


def _peaks(folder: Path, leave_out_units=()) -> list[list]:
    """Per run of a campaign (in run order), the persisted fault-free peak of the threshold test
    in each column (None: no stretch as long as the persistence); runs on the units
    ``leave_out_units`` are left out."""
    with open(folder / "runs.jsonl") as fh:
        recs = [json.loads(line) for line in fh]
    out = {str(u) for u in leave_out_units}
    return [r["peaks"]["threshold"]["pre"] for r in sorted(recs, key=lambda r: r["run"])
            if not r.get("error") and str(r.get("unit")) not in out]


def refused_units(summary: dict) -> list[str]:
    """The units of a fleet campaign whose calibration was refused: they run on the model's
    nominal constants, which a bank for calibrated units is not designed for."""
    units = (summary.get("fleet") or {}).get("units") or {}
    return sorted((u for u, v in units.items()
                   if not (v.get("calibration") or {}).get("accepted", True)), key=int)


def _design_input(data: dict, rc, parameters, estimators) -> dict:
    """The base configuration with a finite threshold on every flag (per estimator), so the
    campaign's design keeps one threshold per flag; the estimates do not depend on it."""
    m = rc.threshold_matrix(parameters, estimators)
    finite = [float(np.nanmin(np.where(np.isfinite(r), r, np.nan))) if np.isfinite(r).any()
              else 1.0 for r in m]
    out = json.loads(json.dumps(data))
    out.setdefault("residuals", {})["threshold"] = {
        p: {e: (float(v) if math.isfinite(v) else finite[i]) for e, v in zip(estimators, m[i])}
        for i, p in enumerate(parameters)}
    return out


def design_toml(base: dict, source: str, thresholds: dict, flags: list[FlagChoice],
                camp: Campaign, hours: float, target: float) -> str:
    """The designed bank configuration: ``base`` with the thresholds, and why each flag is set
    so."""
    data = json.loads(json.dumps(base))
    data.setdefault("residuals", {})["threshold"] = thresholds
    # campaigns' "combined" test is then the designed thresholds (the other tests are not
    # designed here: `ehafdd campaign` designs them, bank-designed.toml)
    data.setdefault("detectors", {})["combine"] = ["threshold"]
    head = [f"# Bank configuration designed by `ehafdd design` from {camp.name}",
            f"# ({camp.source}): {hours:.3g} h of fault-free runs of its plants, drift and "
            "commands (seed "
            f"{camp.seed + DESIGN_SEED_OFFSET}), for {target:g} false "
            "alarm(s) per hour,",
            f"# filters from {source}.  Per flag: designed threshold (method), largest "
            "fault-free peak, decision:"]
    for f in flags:
        head.append(f"#   {f.column:<5} {f.parameter} {f.estimator}: {_sig(f.threshold)} "
                    f"({f.method}), peak {_sig(f.peak)}; {f.why}")
    return "\n".join(head) + "\n" + tomli_w.dumps(data)


def design_bank(camp: Campaign, out: str | Path, *, work: str | Path | None = None,
                runs: int | None = None, workers: int | None = None, validate: bool = True,
                false_alarms_per_hour: float | None = None,
                calibrate=None, bank_folder: str | None = None, progress: bool | None = None,
                drift_check: bool = True, draw_duration_s: float | None = None) -> dict:
    """Design a bank configuration for ``camp``'s plants and drift; write it to ``out``.

    Parameters
    ----------
    camp : Campaign
        Its ``[plant]``, ``[plant.drift]``, fleet and commands are the conditions designed
        for; its process-fault groups say which changes the flags must see; its bank (or the
        model's declared tuning) gives the filters.
    out : path
        The bank configuration TOML to write (atomically).
    work : path, optional
        Folder of the design's campaigns (default ``<out without .toml>-design/`` beside it):
        ``fault-free/`` (the draw) and ``validation/`` (the campaign with the designed file);
        rerun to resume them (a validation of an earlier, different design is replaced).
        ``design.json`` there holds the figures.
    runs : int, optional
        Runs of the fault-free draw (default: the campaign's fault-free runs, else all its runs).
    workers : int, optional
        Local worker processes.
    validate : bool
        Run the campaign itself with the designed file (skipped when it has no fault group).
    false_alarms_per_hour : float, optional
        The rate the thresholds are designed for, shared equally by the flags (default the
        campaign's ``target_false_alarms_per_hour``).  For no false alarm in T hours of
        service, design well below 1 / T.
    calibrate : callable, optional
        ``calibrate(camp, folder) -> (unit folders, calibrations)`` for a fleet with
        ``[calibration]`` (the command line passes the model side's; without it such a fleet is
        refused).
    bank_folder : str, optional
        A generated variant to run instead of ``camp.model``'s (``--constants``, a model file).
    drift_check : bool
        Check the designed file's tolerance of each drifting constant by simulation
        (:func:`check_drift`).
    draw_duration_s : float, optional
        The fault-free draw's run length (default the campaign's): thresholds hold for the
        run length they were designed on, so a bank that monitors for hours is designed on
        long runs (a random walk wanders further in 5 s than in 0.5 s).

    Returns
    -------
    dict
        What ``design.json`` holds: the flags, the thresholds, the smallest isolable change of
        each process fault, the drift each constant tolerates and the validation.

    Raises
    ------
    ConfigError
        Nothing to design from (no fault-free time after the warm-up), or a fleet to calibrate
        without ``calibrate``.
    """
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"{out} is a folder; name the bank configuration file to write "
                          "(BANK.toml)", field="out")
    if false_alarms_per_hour is not None and not (
            false_alarms_per_hour > 0 and math.isfinite(false_alarms_per_hour)):
        raise ConfigError(f"expected a rate > 0 per hour; got {false_alarms_per_hour!r}",
                          field="false_alarms_per_hour")
    work = Path(work) if work is not None else out.with_name(out.stem + "-design")
    manifest = load_manifest(bank_folder or camp.model, verify=False)
    if draw_duration_s is not None:
        res0 = parse_config(_bank_files(camp)[0], manifest, "base").residuals
        shortest = res0.warmup_s + res0.persistence_s
        if not (shortest < draw_duration_s <= MAX_DRAW_S):
            raise ConfigError(f"expected a run length in ({shortest:g}, {MAX_DRAW_S:g}] s (longer "
                              "than the warm-up and the persistence); got "
                              f"{draw_duration_s!r}", field="draw_duration_s")
    base, det, source = _bank_files(camp)
    if det is not None:
        base["detectors"] = det
    base_cfg = parse_config(base, manifest, source)
    rc = base_cfg.residuals
    idx = manifest.parameter_indices
    held = np.array([[base_cfg.q[e, idx[i]] == 0 for e in range(base_cfg.q.shape[0])]
                     for i in range(len(idx))], dtype=bool)
    parameters = manifest.parameter_names
    estimators = [e["name"] for e in manifest["bank"]]
    n_p, n_e = len(parameters), len(estimators)
    if runs is None:
        ff = [g.runs for g in camp.groups if g.target is None]
        runs = sum(ff) if ff else camp.n_runs
    work.mkdir(parents=True, exist_ok=True)
    base_in = work / "design-input.toml"
    write_text(base_in, "# the base configuration with a threshold on every flag (ehafdd "
               "design's fault-free draw)\n"
               + tomli_w.dumps(_design_input(base, rc, parameters, estimators)))
    target = camp.target_false_alarms_per_hour
    if false_alarms_per_hour is not None:
        target = float(false_alarms_per_hour)       # the draw itself does not depend on it
    draw = fault_free_draw(camp, runs, str(base_in), draw_duration_s)

    def run(c: Campaign, folder: Path) -> dict:
        try:
            return _run(c, folder)
        except ScenarioError as exc:               # the work folder holds another campaign's
            if exc.field != "out":
                raise
            raise ConfigError(f"{exc.message} (the design's work folder: its campaign or its "
                              "number of runs changed; use another work folder)",
                              field="work") from None

    calibrated: dict = {}                  # campaign folder -> its units' calibrated banks

    def _run(c: Campaign, folder: Path) -> dict:
        unit_folders = calibrations = None
        if c.calibration is not None:
            if calibrate is None:
                raise ConfigError(f"{camp.source}: the fleet calibrates its units "
                                  "([calibration]); pass calibrate= (the command line does)",
                                  field="calibrate")
            unit_folders, calibrations = calibrate(c, folder)
            calibrated[folder.name] = unit_folders
        return run_campaign(c, folder, workers=workers, bank_folder=bank_folder,
                            unit_folders=unit_folders, calibrations=calibrations,
                            progress=progress)

    s = run(draw, work / "fault-free")
    refused = refused_units(s)
    all_peaks = _peaks(work / "fault-free")
    peaks = _peaks(work / "fault-free", refused)
    # every fault-free run has the same stretch after the warm-up: the hours of the runs kept
    hours = s["fault_free_hours"] * (len(peaks) / len(all_peaks) if all_peaks else 0.0)
    n_cols = n_p * n_e
    if not hours > 0 or all(v is None for r in peaks for v in r):
        why = ("every run is on a unit whose calibration was refused (units "
               f"{', '.join(refused)}): see the draw's summary" if all_peaks and not peaks else
               "; ".join(sorted(set((s.get("design_reason") or {}).values()))) or (
                   "no fault-free stretch after the warm-up as long as the persistence"))
        raise ConfigError(f"{camp.source}: no threshold could be designed from the fault-free "
                          f"draw ({why})", field="runs")
    dm = dmatrix_from_manifest(manifest)
    names = list(dm.columns)                       # parameter-major: p * n_e + e
    in_use = _design_input(base, rc, parameters, estimators)["residuals"]["threshold"]
    per_flag = target / n_cols
    designed = np.zeros((n_p, n_e))
    methods = {}
    top = np.zeros((n_p, n_e))
    for i, p in enumerate(parameters):
        for e, est in enumerate(estimators):
            col = [r[i * n_e + e] for r in peaks]
            seen = [v for v in col if v is not None]
            top[i, e] = max(seen) if seen else math.nan
            if not seen:
                designed[i, e], methods[i, e] = in_use[p][est], "no_data"
                continue
            d = design_threshold(col, hours, per_flag, fallback=in_use[p][est],
                                 heavy_tails=True)
            # rounded up first: the flags are chosen on the thresholds the file will hold
            designed[i, e], methods[i, e] = ceil_significant(d["threshold"], 3), d["method"]
    changes = smallest_fault_changes(camp, manifest)
    active, why = choose_flags(manifest, rc, designed, changes, held)
    flags = [FlagChoice(names[i * n_e + e], parameters[i], estimators[e],
                        float(designed[i, e]), methods[i, e],
                        float(top[i, e]), changes.get(parameters[i], (None,))[0],
                        bool(active[i, e]), why[i, e])
             for i in range(n_p) for e in range(n_e)]
    thresholds = {}
    for i, p in enumerate(parameters):
        row = [float(designed[i, e]) if active[i, e] else math.inf for e in range(n_e)]
        thresholds[p] = row[0] if len(set(row)) == 1 else dict(zip(estimators, row))
    text = design_toml(base, source, thresholds, flags, camp, hours, target)
    final = parse_config(_loads(text), manifest, str(out))  # a valid configuration: isolates
    write_text(out, text)
    dmf = restrict(quiet(dm, final.residuals.quiet_mask(dm.parameters, dm.estimators)),
                   np.isfinite(final.residuals.threshold_matrix(parameters,
                                                                 estimators)).reshape(-1))
    smallest = {}
    for i, f in enumerate(dmf.faults):
        if dmf.kinds[i] != "process":
            continue
        row = dmf.matrix[i].astype(bool)
        thr = final.residuals.threshold_matrix(parameters, estimators).reshape(-1)
        smallest[f] = _sig(float(thr[row].max())) if row.any() else None
    result = {"campaign": camp.name, "campaign_file": camp.source, "out": str(out),
              "work": str(work),
              "base_config": source, "fault_free_draw": {
                  "seed": draw.seed, "runs": runs, "duration_s": draw.duration_s,
                  "hours": hours, "units_left_out": refused,
                  "runs_left_out": len(all_peaks) - len(peaks),
                  "false_alarms_with_base": s["statistics"]["threshold"]["false_alarms"][
                      "false_alarms"]},
              "target_false_alarms_per_hour": target,
              "flags": [f.as_json() for f in flags],
              "thresholds": {p: (v if not isinstance(v, dict) else dict(v))
                             for p, v in thresholds.items()},
              "fault_changes": {p: {"change": _sig(c), "group": g}
                                for p, (c, g) in changes.items()},
              "smallest_isolable_change": smallest, "validation": None}
    if drift_check:
        result["drift_tolerance"] = check_drift(camp, bank_folder or camp.model,
                                                _loads(text), str(out),
                                                unit=_first_unit(draw, calibrated.get(
                                                    "fault-free")))
    if validate and any(g.target is not None for g in camp.groups):
        folder = work / "validation"
        stamp = folder / "designed.sha256"          # which design (and campaign) its runs are of
        digest = hashlib.sha256((text + repr(camp)).encode()).hexdigest()
        if folder.is_symlink() or (folder.exists() and not stamp.is_file()
                                   and any(folder.iterdir())):
            raise ConfigError(f"{folder}: not a validation this design wrote; use another "
                              "work folder, or delete it", field="work")
        if stamp.is_file() and stamp.read_text().strip() != digest:
            shutil.rmtree(folder)                   # an earlier design's: replaced
        folder.mkdir(parents=True, exist_ok=True)
        write_text(stamp, digest + "\n")
        v = run(dataclasses.replace(camp, bank=str(out.resolve())), folder)
        st = v["statistics"]["threshold"]
        result["validation"] = {
            "folder": str(work / "validation"),
            "isolation": {c: st["classes"][c]["isolation"]["p"] for c in st["classes"]
                          if c != "none"},
            "first_alarm_correct": {c: st["classes"][c]["first_alarm_correct"]["p"]
                                    for c in st["classes"] if c != "none"},
            "all_faults": st["all_faults"]["isolation"]["p"] if st["all_faults"] else None,
            "false_alarms": st["false_alarms"]["false_alarms"],
            "fault_free_hours": st["false_alarms"]["hours"],
            "upper95_per_hour": st["false_alarms"]["upper95_per_hour"],
            "weak_classes": weak_classes(folder, st)}
    write_json(work / "design.json", result)
    return result


MAX_DRAW_S = 3600.0       # the longest run of a draw (a campaign's own limit)
WEAK_ISOLATION = 0.9     # a class the validation isolates in fewer runs than this is named


def weak_classes(folder: Path, stats: dict) -> dict:
    """The fault classes the validation isolates in fewer than :data:`WEAK_ISOLATION` of their
    runs, with what those runs read instead (``{class: {"isolation", "read"}}``): a design that
    loses a class (its flags switched off, or thresholds at the bounds of the estimates it needs)
    must say so, not leave it to a user to find in the summary."""
    weak = {c: v["isolation"]["p"] for c, v in stats["classes"].items()
            if c != "none" and v["isolation"]["p"] is not None
            and v["isolation"]["p"] < WEAK_ISOLATION}
    if not weak:
        return {}
    read: dict[str, dict[str, int]] = {c: {} for c in weak}
    with open(folder / "runs.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            c = r.get("expected")
            if c in read and not r.get("error"):
                d = r["tests"]["threshold"]["diagnosis"]
                read[c][d] = read[c].get(d, 0) + 1
    return {c: {"isolation": weak[c], "read": dict(sorted(read[c].items(),
                                                            key=lambda kv: -kv[1]))}
            for c in weak}


def drifting(camp: Campaign) -> list:
    """The constants the campaign declares drifting: a fleet's ``[plant.drift]``, else
    ``[plant]``'s relative ranges (``PlantDraw``s)."""
    return [d for d in (camp.drift if camp.units else camp.plant) if d.rel]


def declared_drift(draw) -> float:
    """The largest relative change a ``PlantDraw`` draws, either sign."""
    return max(declared_per_sign(draw).values())


def declared_per_sign(draw) -> dict[str, float]:
    """The largest relative change a ``PlantDraw`` draws up (``+``) and down (``-``); 0 for a
    sign it never draws."""
    q = draw.quantity
    values = q.choice or (q.lo, q.hi)
    return {"+": _sig(max(max(values), 0.0)), "-": _sig(max(-min(values), 0.0))}


def _first_unit(camp: Campaign, unit_folders: dict | None):
    """``(unit, its calibrated bank folder, its plant table)`` of the first unit of a
    calibrated fleet whose calibration was accepted; None for anything else."""
    if not camp.units or not unit_folders:
        return None
    from ..io.campaign_file import unit_plant
    u = min(unit_folders)
    return u, str(unit_folders[u]), unit_plant(camp, u)


def check_drift(camp: Campaign, model: str, data: dict, source: str, unit=None) -> dict:
    """The tolerance of the bank configuration ``data`` to each constant the campaign declares
    drifting (a fleet's ``[plant.drift]``, else ``[plant]``'s relative ranges), simulated
    (:func:`runtime.studies.tolerance.drift_tolerance`) on the nominal plant, the middle of the
    campaign's command ranges and its run length: where the declared range goes past it, the
    campaign's false alarms come from that drift -- said before the campaign runs.  For a
    calibrated fleet, ``unit`` ``(u, bank folder, plant table)`` is checked instead: that unit's
    plant (its unmodelled effects included) with its calibrated bank, as the fleet runs it.

    Returns ``{constant: {"declared", "tolerance", "sign", "flag", "exceeds"}}`` (``declared``
    the largest relative change the campaign draws; ``tolerance`` None and ``tolerated_up_to``
    where no change up to that raises a flag; a constant the truth does not have:
    ``{"declared", "skipped"}``).
    """
    from ..engine.truth import Truth
    from .tolerance import OperatingPoint, bank_with_detectors, drift_tolerance
    draws = drifting(camp)
    if not draws:
        return {}
    bank, det = bank_with_detectors(unit[1] if unit else model, data, source)
    truth = Truth(bank.truth_ref)
    known = {c["name"] for c in truth.manifest["constants"]}

    def middle(r):
        return 0.5 * (min(r.choice) + max(r.choice)) if r.choice else 0.5 * (r.lo + r.hi)

    point = OperatingPoint(tuple(middle(camp.command[k]) for k in
                                 ("offset_deg", "amplitude_deg", "omega_rad_s")),
                           camp.duration_s, dict(unit[2]) if unit else {})
    out = {}
    for d in draws:
        declared = declared_drift(d)
        if d.name not in known:
            out[d.name] = {"declared": declared,
                           "skipped": f"the truth has no constant {d.name}"}
            continue
        t = drift_tolerance(bank, truth, det, point, d.name, hint=max(declared / 2, 1e-3))
        if "skipped" in t:
            out[d.name] = {"declared": declared, "skipped": t["skipped"]}
            continue
        out[d.name] = drift_verdict(declared_per_sign(d), t)
        if unit:
            out[d.name]["unit"] = int(unit[0])
    return out


def drift_verdict(declared: dict[str, float], t: dict) -> dict:
    """A declared drift (per sign) against a simulated tolerance (``drift_tolerance``): it
    ``exceeds`` when the drift goes past the tolerance of its own sign."""
    if t["tolerance"] == 0.0:                  # the plant as given already raises a flag
        tol = {"+": 0.0, "-": 0.0}
    else:
        tol = {k: t["per_sign"].get(k, {}).get("tolerance", math.inf) for k in ("+", "-")}
    finite = math.isfinite(t["tolerance"])
    return {"declared": max(declared.values()), "declared_per_sign": declared,
            "tolerance": _sig(t["tolerance"]) if finite else None, "sign": t["sign"],
            "flag": t["flag"], **({"breaks": t["breaks"]} if t.get("breaks") else {}),
            "exceeds": any(declared[k] > 0 and declared[k] >= tol[k] for k in ("+", "-")),
            "per_sign": {k: (_sig(v) if math.isfinite(v) else None) for k, v in tol.items()},
            "duration_s": t["duration_s"],
            **({} if finite else {"tolerated_up_to": t["within"][0]})}


def _loads(text: str) -> dict:
    from ..io.tomlio import tomllib
    return tomllib.loads(text)
