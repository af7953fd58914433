"""The final diagnosis of a run and its reason (:func:`verdict`): dropouts, frozen and noisy
channels, dead estimators, too little data or excitation, then the flags; with the sensor
channels' report and the innovation consistency it rests on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..engine.bank import Bank
from ..fdi.diagnosis import NONE, UNKNOWN
from ..fdi.health import innovation_consistency
from ..fdi.residuals import Evaluation, evidence
from .data import StudyData
from .monitors import channel_noise, channel_ranges


@dataclass(frozen=True)
class Verdict:
    """The final diagnosis of a run with its reason, and the reports it rests on."""

    diagnosis: str            # a fault, faults in sequence joined by "+", "none" or "unknown"
    reason: str               # why, in words (result.json: ``diagnosis_reason``)
    sensor_channels: dict     # per channel: :func:`channel_report`
    innovations: list[dict]   # per estimator: runtime.fdi.health.innovation_consistency


def verdict(bank: Bank, data: StudyData, fault_start: float | None = None) -> Verdict:
    """The final diagnosis with its reason, the sensor channels' report and the innovation
    consistency (docs/failure-behaviour.md; the exported C's ``verdict`` is the same rule).

    In order: a sensor whose measurement dropped out longer than ``dropout_s`` is the
    diagnosis (two or more, or flags its row does not raise: ``unknown``); else what the
    flags say holds at the end (faults in sequence, :func:`flag_diagnosis`; with an estimator
    dead, on the live ones only, never ``none``); with channels far noisier than their
    sensors, ``unknown`` unless the flags name only those sensors or their rows raise exactly
    the flags; a frozen input (a channel of a sensor without a D-matrix row) and flags up:
    ``unknown``; where the flags say ``unknown``, sensors frozen at one value whose D-matrix rows
    together raise exactly the flags are named; ``none`` with too little data or too little
    excitation after the warm-up is ``unknown`` (no evidence is not "no fault"); a verdict
    reached while the inputs no longer excite the plant is held (``excitation.held``).
    """
    rc = bank.config.residuals
    drops = channel_report(bank, data)
    sensors = {m["name"]: m.get("sensor") or m["name"]
               for m in bank.manifest["inputs"] + bank.manifest["measurements"]}
    dropped = sorted({sensors[c] for c, r in drops.items() if r["dropout"]})
    n_meas = [len(e["measurements"]) for e in bank.manifest["bank"]]
    consistency = innovation_consistency(data.t, data.nis, n_meas, rc.nis_window_s,
                                         rc.nis_factor, rc.nis_duration_s)
    if len(dropped) == 1:
        why = f"dropout of {dropped[0]} longer than {rc.dropout_s} s"
        extra = _unexplained_by(bank, data.evaluation, dropped[0])
        if extra:
            return Verdict(UNKNOWN, why + f", but {extra} are up too, which a lost "
                           f"{dropped[0]} does not raise: the other channels are not "
                           "trustworthy either (swapped or mislabelled channels, or a second "
                           "fault)", drops, consistency)
        return Verdict(dropped[0], why, drops, consistency)
    if len(dropped) > 1:
        return Verdict("unknown", f"dropouts of {', '.join(dropped)}", drops, consistency)
    diagnosis, reason = _flag_verdict(bank, data, fault_start, drops, sensors)
    held = held_since(bank, data)
    if held is not None:
        reason += (f"; held: the inputs have not excited the plant since {held:.4f} s, so the "
                   "flags cannot be reassessed (they keep their last values)")
    return Verdict(diagnosis, reason, drops, consistency)


def _flag_verdict(bank: Bank, data: StudyData, fault_start, drops: dict,
                  sensors: dict) -> tuple[str, str]:
    ev = data.evaluation
    flagged = flag_diagnosis(ev)
    noisy = _noisy_verdict(bank, ev, drops, sensors, flagged)
    if noisy is not None:
        return noisy
    frozen_inputs = _stuck_inputs(bank, drops, sensors)
    if frozen_inputs and flagged != NONE:
        return UNKNOWN, (f"the input(s) {frozen_inputs} read one value for longer than the "
                         "dropout time: the bank is driven by a frozen input, so no fault can "
                         "be read from the flags")
    dead = [bank.names[e] for e in range(len(bank.names))
            if len(ev.valid) and not ev.valid[-1, e]]
    if flagged == UNKNOWN:
        named = _stuck_explains(bank, ev, drops, sensors)
        if named is not None:
            frozen = ", ".join(f"{c} at {drops[c]['stuck_value']:g} since "
                               f"{drops[c]['stuck_since_s']:.4f} s" for c in named[1])
            return named[0], (f"the flags raise the rows of {named[0]} together, and those "
                              f"sensors read one value for longer than the dropout time: "
                              f"{frozen}")
    if dead:
        why = (f"estimator(s) {', '.join(dead)} not live at the end (diverged, or warming up "
               "after a recovery): their flags are no evidence; isolated on the live "
               "estimators' flags")
        if flagged == UNKNOWN:
            why += ", which no single fault explains together with the divergence"
        return flagged, why
    if ev.invalid_estimators:
        why = (f"estimator(s) {', '.join(ev.invalid_estimators)} diverged and recovered; "
               "flags")
    else:
        why = "flags"
    if flagged == UNKNOWN:
        amb = _ambiguity(bank, ev)
        if amb:
            return UNKNOWN, why + f": {amb}"
    enough = data_evidence(bank, data, fault_start)
    if flagged == NONE and not enough["sufficient"]:         # no evidence is not "no fault"
        return UNKNOWN, f"too little data: {enough['reason']}"
    if flagged == NONE and not enough["excited"]:
        return UNKNOWN, f"not excited: {enough['excitation_reason']}"
    seq = ev.sequence or {}
    if len(seq.get("holding", [])) > 1:
        steps = "; ".join(f"{d['fault']} from {d['start_s']:.4f} s (isolated on "
                          + ("its signature" if d["isolated_on"] == "signature" else
                             f"the flags {'+'.join(d['isolated_on'])} does not explain")
                          + ")" for d in seq["diagnoses"] if d["fault"] in seq["holding"])
        return flagged, f"flags: faults in sequence, all holding at the end: {steps}"
    return flagged, why


def _noisy_verdict(bank: Bank, ev: Evaluation, drops: dict, sensors: dict, flagged: str):
    """The verdict when channels read far noisier than their sensors (``NoiseTracker``), else
    None.  A noisy channel of a sensor without a D-matrix row (an input), or flags that the
    noisy sensors do not explain: ``unknown``; the flags naming only noisy sensors: they stand;
    the noisy sensors' rows raising exactly the flags: those sensors."""
    from ..fdi.sequence import JOIN, label
    dm = bank.dmatrix()
    noisy = [c for c, r in drops.items() if r.get("noisy")]
    if not noisy or not len(ev.valid):
        return None
    text = ", ".join(f"{c} ({drops[c]['noise_ratio']:.3g} x its declared noise)" for c in noisy)
    why = f"the channels {text} read far noisier than their sensors"
    if any(sensors[c] not in dm.faults for c in noisy):
        return UNKNOWN, why + ": no fault can be read from the flags"
    names = [f for f in dm.faults if any(sensors[c] == f for c in noisy)]
    named = [] if flagged in (NONE, UNKNOWN) else flagged.split(JOIN)
    if named and set(named) <= set(names):
        return flagged, why + "; the flags name them"
    if _rows_raise_the_flags(dm, ev, names):
        return label(names), why + ", and their rows raise exactly the flags"
    return UNKNOWN, why + ": the flags cannot be read as a fault"


def _rows_raise_the_flags(dm, ev: Evaluation, faults: list[str]) -> bool:
    """The D-matrix rows of ``faults`` together raise exactly the flags of the diagnosis
    (``signature``: the last settled stretch's) on the estimators live at the end."""
    from ..fdi.diagnosis import live_columns
    rows = dm.matrix.astype(bool)
    union = np.logical_or.reduce([rows[dm.faults.index(f)] for f in faults])
    live = live_columns(dm, ~ev.valid[-1])
    return bool(np.array_equal(union[live], np.asarray(ev.signature, dtype=bool)[live]))


def _unexplained_by(bank: Bank, ev: Evaluation, sensor: str) -> str:
    """The final flags (of live estimators) that ``sensor``'s D-matrix row does not raise, as
    text ('' when its row explains them all, or the sensor has no row)."""
    from ..fdi.diagnosis import live_columns
    dm = bank.dmatrix()
    if sensor not in dm.faults or not len(ev.valid):
        return ""
    live = live_columns(dm, ~ev.valid[-1])
    extra = ev.final_flags.astype(bool) & ~dm.row(sensor).astype(bool) & live
    return ", ".join(c for c, x in zip(dm.columns, extra) if x)


def _stuck_inputs(bank: Bank, drops: dict, sensors: dict) -> str:
    """The channels frozen at the end whose sensor has no D-matrix row (the model's inputs), as
    text ('' when there are none)."""
    dm = bank.dmatrix()
    return ", ".join(f"{c} at {drops[c]['stuck_value']:g} since {drops[c]['stuck_since_s']:.4f} s"
                     for c, r in drops.items() if r.get("stuck") and sensors[c] not in dm.faults)


def _stuck_explains(bank: Bank, ev: Evaluation, drops: dict, sensors: dict):
    """(label, channels) of the sensors frozen at the end whose D-matrix rows together raise
    exactly the flags of the diagnosis (``signature``: those of the last settled stretch, on
    the live estimators); None when there are none."""
    from ..fdi.sequence import label
    dm = bank.dmatrix()
    frozen = [c for c, r in drops.items() if r.get("stuck")]
    names = [f for f in dm.faults if any(sensors[c] == f for c in frozen)]
    if not names or not len(ev.valid) or not _rows_raise_the_flags(dm, ev, names):
        return None
    return label(names), [c for c in frozen if sensors[c] in names]


def _ambiguity(bank: Bank, ev: Evaluation) -> str | None:
    """Why the final flags are ``unknown`` when they are the rows of two sets of faults."""
    from ..fdi.sequence import ambiguous
    dm = bank.dmatrix()
    rows = dm.matrix.astype(bool)
    sig = ev.final_flags.astype(bool)
    from itertools import combinations
    for size in (2, 3):
        for combo in combinations(dm.faults, size):
            union = np.logical_or.reduce([rows[dm.faults.index(f)] for f in combo])
            if np.array_equal(union, sig):
                other = ambiguous(dm, combo)
                if other is not None:
                    return (f"{dm.format_row(sig.astype(int))} is raised by "
                            f"{'+'.join(combo)} and by {'+'.join(other)} alike")
    return None


def held_since(bank: Bank, data: StudyData) -> float | None:
    """When the inputs stopped exciting the plant, if they do not at the end (else None)."""
    exc = data.excitation
    if exc is None or exc.last or exc.unexcited_since is None:
        return None
    t0 = float(data.t[0]) if len(data.t) else 0.0
    return t0 + exc.unexcited_since * bank.T


def channel_report(bank: Bank, data: StudyData) -> dict:
    """Per channel: missing samples, the longest gap and dropout (``DropoutTracker``), the
    values rejected as bad (infinite or outside the declared range) and whether it is frozen
    at one value at the end (``StuckTracker``)."""
    rc = bank.config.residuals
    t0 = float(data.t[0]) if len(data.t) else 0.0
    out = data.dropouts.report(rc.dropout_s, t0) if data.dropouts else {}
    stuck = data.stuck.report(data.dropouts.T if data.dropouts else bank.T, t0) \
        if data.stuck else {}
    noisy = data.noise.report(channel_noise(bank)) if data.noise else {}
    lo, hi = channel_ranges(bank)
    for j, (name, r) in enumerate(out.items()):
        r["rejected_samples"] = int(data.rejected[j]) if data.rejected is not None else 0
        r["range"] = [None if not np.isfinite(lo[j]) else float(lo[j]),
                      None if not np.isfinite(hi[j]) else float(hi[j])]
        r.update(stuck.get(name, {"stuck": False, "stuck_value": None, "stuck_since_s": None}))
        r.update(noisy.get(name, {"noisy": False, "noise_level": None, "noise_ratio": None}))
    return out


def flag_diagnosis(ev: Evaluation) -> str:
    """What the flags say holds at the end: faults in sequence joined by ``+``
    (:mod:`runtime.fdi.sequence`); for a single fault the paper's single-fault logic."""
    return ev.sequence["diagnosis"] if ev.sequence else ev.diagnosis


def data_evidence(bank: Bank, data: StudyData, fault_start: float | None = None) -> dict:
    """:func:`runtime.fdi.residuals.evidence` of one run with the bank's residual settings,
    and whether the inputs excited the plant long enough after the warm-up for a flag to rise
    and a diagnosis to settle (``excited``, ``excited_samples``, ``needed_excited_samples``,
    ``excitation_reason``)."""
    rc = bank.config.residuals
    t0 = float(data.t[0]) if len(data.t) else 0.0
    out = evidence(data.n_samples, bank.T, t0, rc.warmup_s, rc.persistence_s, rc.settle_s,
                   fault_start)
    need = bank.manifest.samples(rc.persistence_s, 1) + bank.manifest.samples(rc.settle_s, 1)
    got = data.excitation.excited_after_warmup if data.excitation else need
    out.update(excited=bool(got >= need), excited_samples=int(got),
               needed_excited_samples=int(need),
               excitation_reason=None if got >= need else (
                   f"the inputs excited the plant for {got} samples ({got * bank.T:g} s) after "
                   f"the warm-up; a flag needs persistence + settling = {need} samples "
                   f"({need * bank.T:g} s) of excitation to rise and settle: move the actuator "
                   "(a step or a sine) and record again"))
    return out
