"""Fleets: the runtime's side of calibrating each unit of a campaign's fleet before its runs.

A campaign with ``[plant] units = N`` and ``[calibration]`` simulates one fault-free recording
per unit (its drawn plant, no drift; the calibration's command, duration and seed) and has it
calibrated.  Calibration is model-side analysis: :func:`calibrate_units` takes the fit as a
function (``runtime/crossing.py`` hands in modelgen's, the one allowed direction) and returns
the calibrated banks' folders for :func:`runtime.studies.campaign.run_campaign`.  This module
simulates, names the files, records what each unit's calibration found and decides what can be
reused on resume (a unit's calibration is redone only when what it depends on changed).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..engine.bank import Bank
from ..engine.truth import Truth
from ..io.atomic import write_json
from ..io.campaign_file import Campaign, unit_plant
from ..io.scenario import parse_scenario
from .simulate import simulate

UNITS = "units"


def unit_dir(out: str | Path, unit: int) -> Path:
    """The folder of fleet unit ``unit`` under a campaign's output folder."""
    return Path(out) / UNITS / f"unit-{unit:04d}"


def calibration_identity(camp: Campaign, unit: int, manifest: dict) -> str:
    """sha256 of what unit ``unit``'s calibration depends on: its plant, the calibration
    settings, the model's generated files."""
    blob = json.dumps({"plant": unit_plant(camp, unit), "calibration": camp.calibration.as_json(),
                       "model": camp.model, "files": manifest.get("files", {})},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def reusable(camp: Campaign, unit: int, manifest: dict, out) -> dict | None:
    """The recorded calibration of ``unit`` in ``out`` if it is still valid, else None."""
    path = unit_dir(out, unit) / "calibration.json"
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("identity") != calibration_identity(camp, unit, manifest):
        return None
    constants = rec.get("constants")
    return rec if constants and Path(constants).is_file() else None


def unit_recording(camp: Campaign, unit: int, bank: Bank, truth: Truth, path: Path) -> Path:
    """Simulate unit ``unit``'s fault-free calibration recording into ``path`` (CSV)."""
    cal = camp.calibration
    sc = parse_scenario({"name": f"{camp.name}-unit-{unit:04d}-calibration",
                         "duration_s": cal.duration_s, "seed": cal.seed + unit,
                         "model": camp.model, "command": dict(cal.command),
                         "plant": unit_plant(camp, unit)}, f"unit {unit} calibration")
    path.parent.mkdir(parents=True, exist_ok=True)
    simulate(sc, bank, truth, recording_path=path)
    return path


def record_calibration(camp: Campaign, unit: int, manifest: dict, out, constants: Path,
                       accepted: bool, fitted: dict, warnings: list[str]) -> dict:
    """Write ``units/unit-XXXX/calibration.json``: what the unit's calibration found."""
    rec = {"unit": unit, "identity": calibration_identity(camp, unit, manifest),
           "constants": str(constants), "accepted": bool(accepted), "fitted": fitted,
           "warnings": list(warnings), "plant": unit_plant(camp, unit)}
    write_json(unit_dir(out, unit) / "calibration.json", rec)
    return rec


def calibrate_units(camp: Campaign, out, fit_unit, variant) -> tuple[dict, dict]:
    """Calibrate every unit of a fleet on its own fault-free recording; reuse what ``out``
    already holds for an unchanged unit.

    Parameters
    ----------
    camp : Campaign
        A campaign with ``[calibration]`` and ``units``.
    out : str or Path
        The campaign's output folder (``units/unit-XXXX/`` under it).
    fit_unit : callable
        ``fit_unit(recording, folder) -> (constants path or None, fitted, warnings)``: the fit
        (model-side: :func:`runtime.crossing.calibrate_fleet` hands modelgen's in); ``None``
        when the fit refused, an accepted calibration has no warnings.
    variant : callable
        ``variant(constants path) -> folder`` of the calibrated bank.

    Returns
    -------
    folders, found : dict, dict
        unit -> calibrated bank folder (accepted units only: the others run the model's nominal
        bank), and unit -> ``{"accepted", "fitted", "warnings"}``.
    """
    from ..contract.loader import load_manifest
    manifest = load_manifest(camp.model)
    bank = Bank(camp.model)
    truth = Truth(bank.truth_ref)
    folders, found = {}, {}
    for u in range(camp.units):
        rec = reusable(camp, u, manifest, out)
        if rec is None:
            d = unit_dir(out, u)
            path = unit_recording(camp, u, bank, truth, d / "recording.csv")
            constants, fitted, warnings = fit_unit(path, d)
            rec = record_calibration(camp, u, manifest, out,
                                     d / "none" if constants is None else constants,
                                     constants is not None and not warnings, fitted, warnings)
            path.unlink(missing_ok=True)            # the recording is re-made on demand
        found[u] = {k: rec[k] for k in ("accepted", "fitted", "warnings")}
        if rec["accepted"]:
            folders[u] = variant(rec["constants"])
    return folders, found
