"""Fault studies and recordings, the entry points: :func:`run_study` (a scenario's truth and bank
side by side, :mod:`.simulate`), :func:`diagnose_recording` and :func:`run_recording` (a
recording through the bank, :mod:`.replay`), each with its verdict (:mod:`.verdict`) and
``result.json`` (:mod:`.result`), the figures and ``report.html``.

The public names of the modules beside it are re-exported here: this module held them all
once, and callers import them from it.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..engine.bank import Bank
from ..engine.truth import Truth
from ..errors import ConfigError
from ..io.atomic import staged_directory, write_json
from ..io.config import BankConfig
from ..io.recording import read_recording
from ..io.scenario import Scenario
from .data import CHUNK, MAX_STORED, StudyData
from .evaluation import evaluate_bank, live_mask
from .monitors import (channel_noise, channel_ranges, excitation_monitor, noise_tracker,
                       stuck_tracker)
from .replay import replay
from .result import FINAL_WINDOW_S, result_dict
from .simulate import fault_records, simulate, truth_ratio
from .verdict import Verdict, channel_report, data_evidence, flag_diagnosis, held_since, verdict

__all__ = [
    # the entry points
    "run_study", "run_recording", "diagnose_recording", "recording_name",
    # defined in the modules beside it
    "CHUNK", "MAX_STORED", "StudyData", "evaluate_bank", "live_mask",
    "channel_noise", "channel_ranges", "excitation_monitor", "noise_tracker", "stuck_tracker",
    "replay", "FINAL_WINDOW_S", "result_dict", "fault_records", "simulate", "truth_ratio",
    "Verdict", "channel_report", "data_evidence", "flag_diagnosis", "held_since", "verdict",
]


def run_study(scenario: Scenario, out: str | Path, config: BankConfig | str | None = None,
              figures: bool = True, recording: bool = True, bank: Bank | None = None,
              html: bool = True) -> dict:
    """Run one scenario; write ``result.json``, the recording, the figures and ``report.html``
    (the interactive report, :mod:`runtime.report.html`) to ``out``.

    The folder is built beside ``out`` and published when complete (see
    :func:`runtime.io.atomic.staged_directory`): a study killed at any moment leaves either the
    complete previous outputs, the complete new ones, or none.  ``result.json`` names the final
    paths (``recording``, ``figures``, ``report_html``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    bank = bank or Bank(scenario.model, config)
    truth = Truth(bank.truth_ref)
    with staged_directory(out) as stage:
        rec_path = stage / "recording.csv" if recording else None
        data = simulate(scenario, bank, truth, rec_path, keep_channels=html)
        res = result_dict(scenario, bank, data, str(out / "recording.csv") if recording else None,
                          time.perf_counter() - t0)
        if figures:
            from ..report.figures import study_figures
            res["figures"] = [str(out / p.name) for p in study_figures(scenario.name, bank, data, stage)]
        _write_html(res, scenario.name, bank, data, stage, out, html)
        res["wall_time_s"] = round(time.perf_counter() - t0, 4)
        write_json(stage / "result.json", res)
    return res


def _write_html(res: dict, name: str, bank: Bank, data: StudyData, stage: Path, out: Path,
                html: bool) -> None:
    """Write ``report.html`` into the staging folder and name it in the result (None: not
    written)."""
    res["report_html"] = str(out / "report.html") if html else None
    if html:
        from ..report.html import write_report
        write_report(stage / "report.html", name, bank, data, res)


def diagnose_recording(path, model: str = "eha", config=None, column_map: dict | None = None,
                       fault_start_s: float | None = None, bank: Bank | None = None):
    """Diagnose a recording in memory: read, validate and replay it through the bank.

    Parameters
    ----------
    path : str, Path or pandas.DataFrame
        The recording (:func:`runtime.io.recording.read_recording`: any of its formats, or a
        DataFrame with the time as its index or a column).
    model, config
        The bank (a model name or generated folder, and its configuration).
    column_map : dict, optional
        signal -> {column, unit} (:mod:`runtime.io.columns`).
    fault_start_s : float, optional
        When the fault is known to have begun (s, on the recording's time axis).
    bank : Bank, optional
        A loaded bank to use instead of ``model`` and ``config``.

    Returns
    -------
    bank : Bank
    rec : Recording
    data : StudyData
    res : dict
        The ``result.json`` content (without ``figures``).

    Raises
    ------
    RecordingError
        The recording cannot be read or validated.
    ConfigError
        ``fault_start_s`` lies outside the recording.
    """
    t0 = time.perf_counter()
    bank = bank or Bank(model, config)
    units = {q["name"]: q["unit"] for q in bank.manifest["inputs"] + bank.manifest["measurements"]}
    signals = {name: units[name] for name in bank.input_names + bank.measurement_names}
    rec = read_recording(path, signals, bank.T, column_map,
                         max_gap_s=bank.config.residuals.dropout_s)
    if fault_start_s is not None and not (rec.t[0] <= fault_start_s <= rec.t[-1]):
        raise ConfigError(f"{fault_start_s:g} s is outside the recording "
                          f"({rec.t[0]:g} to {rec.t[-1]:g} s): give the fault's start on the "
                          "recording's time axis", field="fault_start_s")
    sd = replay(bank, rec.t, rec.data, rec.ratio)
    res = result_dict(None, bank, sd, rec.path, time.perf_counter() - t0, fault_start_s)
    res["scenario"] = recording_name(path)
    res["ignored_columns"] = list(rec.ignored)
    res["recording_info"] = rec.info()
    return bank, rec, sd, res


def recording_name(path) -> str:
    """A recording's name in results and figures: the file's stem, ``recording`` for a
    DataFrame."""
    return Path(path).stem if isinstance(path, (str, Path)) else "recording"


def run_recording(path, out: str | Path, model: str = "eha", config=None,
                  figures: bool = True, column_map: dict | None = None,
                  fault_start_s: float | None = None, html: bool = True) -> dict:
    """Diagnose a recording; write ``result.json``, figures and ``report.html`` to ``out``.

    ``path`` is a file in any format :func:`runtime.io.recording.read_recording` reads, or a
    pandas DataFrame.  ``column_map`` (signal -> {column, unit}, :mod:`runtime.io.columns`)
    names the columns and units of a test stand's file; the sample period may be any integer
    multiple of the model's T.  ``fault_start_s``: when the fault is known to have begun
    (seconds on the recording's time axis); the delays and false alarms are then reported
    against it.
    """
    if figures:
        from ..report.figures import preload
        preload()
    bank, _, sd, res = diagnose_recording(path, model, config, column_map, fault_start_s)
    out = Path(out)
    name = recording_name(path)
    with staged_directory(out) as stage:
        if figures:
            from ..report.figures import study_figures
            res["figures"] = [str(out / p.name) for p in study_figures(name, bank, sd, stage)]
        _write_html(res, name, bank, sd, stage, out, html)
        write_json(stage / "result.json", res)
    return res
