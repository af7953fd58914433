"""Monte Carlo fault campaigns: run many seeded scenarios of one campaign file on a local process
pool or a Dask cluster, and write the summary.

This module owns the execution: the workers (which receive library paths, configuration data and
run specifications, never ctypes handles, and build their ``Bank`` and ``Truth`` once), the
executors and the progress bar.  The file and its plan are :mod:`runtime.io.campaign_file`, the
results file :mod:`.campaign_records`, the statistics :mod:`.campaign_stats`, the Markdown and ROC
figures :mod:`runtime.report.campaign`.  The work of one run is
:func:`runtime.studies.simulate.simulate` plus :func:`runtime.fdi.detectors.evaluate_run`.

``summary.json`` is a pure function of the campaign file, the bank configuration and the generated
models: the same bytes on any executor and any number of workers, except its last top-level object
``run_info`` (wall time, executor, workers, host).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import socket
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..contract.loader import load_manifest
from ..engine.bank import Bank
from ..engine.truth import Truth
from ..errors import ConfigError, ScenarioError
from ..fdi.detectors import evaluate_run
from ..io.atomic import write_json, write_text
from ..io.campaign_file import Campaign, plan_runs
from ..io.config import parse_config
from ..io.detector_config import DetectorConfig, parse_detectors
from ..io.scenario import parse_scenario
from ..io.tomlio import read_toml
from ..report.campaign import fleet_figure, roc_figures, summary_markdown
from .campaign_records import Appender, FolderLock, read_results
from .campaign_stats import designed_config_toml, fleet_summary, summarize
from .result import FINAL_WINDOW_S
from .simulate import simulate

RESULTS = "runs.jsonl"
IDENTITY = "campaign.json"
FORMAT = 1


def _err(msg: str) -> ScenarioError:
    return ScenarioError(msg)


def progress_bar(total: int, done: int = 0, enabled: bool | None = None) -> tqdm:
    """The campaign's progress bar (tqdm): on a terminal by default, silent elsewhere."""
    return tqdm(total=total, initial=done, unit="run", desc="runs", disable=None if enabled is None
                else not enabled, leave=False, dynamic_ncols=True)


# -- workers --------------------------------------------------------------------------------------

_WORKER_CACHE: dict = {}
_WORKER_LOCK = threading.Lock()


# glibc's malloc returns every freed block above its mmap threshold (and the top of the heap
# above its trim threshold) to the system, so each run's histories (megabytes) were fresh pages:
# page faults cost a sixth of a 0.5 s run.  A worker keeps them instead (32 MiB is glibc's
# largest mmap threshold on 64-bit); nothing changes where mallopt is not glibc's.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MALLOC_SETTINGS = ((M_MMAP_THRESHOLD, 32 * 1024 * 1024), (M_TRIM_THRESHOLD, 256 * 1024 * 1024))
_MALLOC_TUNED: list = []


def keep_freed_memory() -> bool:
    """Once per process: let malloc keep freed blocks for reuse (glibc ``mallopt``)."""
    if _MALLOC_TUNED:
        return _MALLOC_TUNED[0]
    ok = False
    try:
        import ctypes
        import ctypes.util
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = getattr(libc, "mallopt", None)
        if mallopt is not None:
            ok = all(mallopt(param, value) == 1 for param, value in MALLOC_SETTINGS)
    except OSError:
        ok = False
    _MALLOC_TUNED.append(ok)
    return ok


def _setup(job: dict):
    """The worker's Bank, Truth and detector configuration, built once per process and thread
    from the paths and data the parent shipped (ctypes handles do not pickle; the detector
    configuration arrives parsed)."""
    key = (job["key"], threading.get_ident())
    with _WORKER_LOCK:
        hit = _WORKER_CACHE.get(key)
    if hit is not None:
        return hit
    keep_freed_memory()
    manifest = load_manifest(job["model"])
    cfg = parse_config(job["bank_data"], manifest, job["bank_source"])
    lib = job["bank_library"] if Path(job["bank_library"]).is_file() else None
    bank = Bank(job["model"], cfg, library=lib)
    tlib = job["truth_library"] if Path(job["truth_library"]).is_file() else None
    truth = Truth(job["truth_model"], library=tlib)
    det = job["detector_config"]      # parsed in the parent (its NIS defaults need scipy,
                                      # an import a worker is spared)
    units = {}
    for u, ub in (job.get("unit_banks") or {}).items():      # a fleet: each unit's calibrated bank
        ulib = ub["library"] if Path(ub["library"]).is_file() else None
        units[int(u)] = Bank(ub["model"], parse_config(job["bank_data"],
                                                       load_manifest(ub["model"]),
                                                       job["bank_source"]), library=ulib)
    with _WORKER_LOCK:
        _WORKER_CACHE[key] = (bank, truth, det, units)
    return bank, truth, det, units


def _estimate_error(data, bank, target: str) -> dict | None:
    states = bank.manifest["states"]
    j = next((i for i, s in enumerate(states) if s.get("fault") == target), None)
    if j is None or data.truth is None or states[j]["name"] not in data.truth_names:
        return None
    sel = data.t >= data.t[-1] - FINAL_WINDOW_S
    truth = data.truth[-1, data.truth_names.index(states[j]["name"])]
    with np.errstate(invalid="ignore"):
        final = np.nanmean(data.estimates[sel, :, j], axis=0)
    return {e: (None if not np.isfinite(final[k]) else float(final[k] / truth - 1.0))
            for k, e in enumerate(bank.names)}


def plan_record(spec: dict) -> tuple[dict, object]:
    """The fields of a run's record that come from its plan (before it is simulated), and its
    parsed scenario: what ``run_one`` writes first, and what tests build records from."""
    sc = parse_scenario(spec["scenario"], f"run {spec['run']}")
    f = sc.faults[0] if sc.faults else None
    rec = {"run": spec["run"], "group": spec["group"], "subset": spec["subset"],
           "seed": spec["seed"], "target": spec["target"], "mode": spec["mode"],
           "expected": sc.expected(), "start_s": f.start_s if f else None,
           "value": f.value if f else None, "scale": f.scale if f else None,
           "end_s": f.end_s if f else None,
           "command": [sc.command.offset_deg, sc.command.amplitude_deg, sc.command.omega_rad_s],
           "plant": sc.plant.as_table() or None, "unit": spec.get("unit")}
    return rec, sc


def _add(total: dict, part: dict) -> None:
    for k, v in part.items():
        total[k] = total.get(k, 0) + v


def run_one(spec: dict, bank: Bank, truth: Truth, detectors: DetectorConfig,
            stage_cpu_s: dict | None = None) -> dict:
    """Simulate one planned run and evaluate every test: the run's record (deterministic).

    ``stage_cpu_s``: a dict to which the CPU seconds of the run's compiled truth and bank loops
    are added (``truth``, ``bank``; :attr:`StudyData.stage_cpu_s`) and ``runs`` one, for
    ``run_info``; a run whose truth became non-finite adds nothing (its partial loops are not
    timed)."""
    rec, sc = plan_record(spec)
    f = sc.faults[0] if sc.faults else None
    try:
        data = simulate(sc, bank, truth)
    except FloatingPointError as exc:          # the truth became non-finite: a result, not a crash
        rec["error"] = str(exc)
        return rec
    if stage_cpu_s is not None:
        _add(stage_cpu_s, {**data.stage_cpu_s, "runs": 1})
    rec.update(evaluate_run(data, bank, detectors, sc.fault_start_s))
    rec["estimate_error"] = (_estimate_error(data, bank, f.target)
                             if f is not None and not f.is_sensor else None)
    rec["error"] = None
    return rec


def record_line(rec: dict) -> bytes:
    """One ``runs.jsonl`` line: ``rec`` as compact sorted JSON (no NaN), newline-terminated,
    UTF-8."""
    return (json.dumps(rec, sort_keys=True, separators=(",", ":"), allow_nan=False)
            + "\n").encode("utf-8")


def run_chunk(job: dict, specs: list[dict]) -> list[bytes]:
    """Worker entry point: run the specs in order; return one complete JSON line per run."""
    return run_chunk_timed(job, specs)[0]


def run_chunk_timed(job: dict, specs: list[dict]) -> tuple[list[bytes], float, dict]:
    """:func:`run_chunk`, the CPU time its runs took in the worker (the process's, s: a run of
    up to ``CHUNK`` samples is one thread, a longer one adds its truth thread), and the part of
    it in the compiled truth and bank loops (``{"truth": s, "bank": s, "runs": n}``, n the runs
    that completed their simulation), which ``run_info`` reports per run: unlike wall time they
    depend little on other jobs sharing the cores."""
    bank, truth, det, units = _setup(job)
    stages: dict = {}
    c0 = time.process_time()
    lines = [record_line(run_one(s, units.get(s.get("unit"), bank), truth, det, stages))
             for s in specs]
    return lines, time.process_time() - c0, stages


# -- running --------------------------------------------------------------------------------------

def _bank_files(camp: Campaign) -> tuple[dict, dict | None, str]:
    """The bank configuration data (without ``[detectors]``), the detectors table, its source."""
    if camp.bank is None:
        manifest = load_manifest(camp.model, verify=False)
        data = dict(manifest.get("default_config") or {})
        return data, data.pop("detectors", None), f"declared tuning of {camp.model}"
    path = Path(camp.bank)
    data = read_toml(path, ConfigError)
    det = data.pop("detectors", None)
    return data, det, str(path)


def _generated_hashes(model: str, truth_model: str) -> dict:
    out = {}
    for m in (model, truth_model):
        man = load_manifest(m, verify=False)
        out[man.get("model", str(m))] = man.get("files", {})
    return out


def _detector_settings(det: DetectorConfig) -> dict:
    tests = {t: {"columns": list(c.columns), "threshold": [float(v) for v in c.threshold],
                 "persistence_s": c.persistence_s, "clear_s": c.clear_s, "drift": c.drift,
                 "window_s": c.window_s} for t, c in
             (("cusum", det.cusum), ("glr", det.glr), ("nis", det.nis))}
    return {"period_s": det.period_s, "combine": list(det.combine), "scale": det.scale, **tests}


def campaign_identity(camp: Campaign, plan: list[dict], bank_data: dict, det: DetectorConfig,
                      generated: dict) -> str:
    """sha256 of everything a run's record depends on: the plan, the bank configuration, the
    resolved detector settings and the generated models' file hashes."""
    blob = json.dumps({"format": FORMAT, "plan": plan, "bank": bank_data,
                       "detectors": _detector_settings(det), "generated": generated},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


MAX_CHUNK = 16          # runs per task at most (a task's result is written when it ends)


def _chunks(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _guided_chunks(items: list, workers: int) -> list[list]:
    """Tasks of decreasing size (guided self-scheduling): each takes a quarter of the remaining
    runs' share of a worker, at most ``MAX_CHUNK`` and at least one, so the tasks are big while
    many runs remain (the scheduler's cost per task amortised) and single runs at the end (no
    worker waits long for the last task of another)."""
    out, i, n = [], 0, len(items)
    while i < n:
        size = max(1, min(MAX_CHUNK, math.ceil((n - i) / (4 * max(1, workers)))))
        out.append(items[i:i + size])
        i += size
    return out


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                     # pragma: no cover
        return max(1, os.cpu_count() or 1)


def run_campaign(camp: Campaign, out: str | Path, *, workers: int | None = None,
                 scheduler: str | None = None, executor: Executor | None = None,
                 chunk: int | None = None, progress: bool | None = None,
                 bank_folder: str | None = None, unit_folders: dict | None = None,
                 calibrations: dict | None = None) -> dict:
    """Run (or resume) a campaign into ``out``; write and return the summary.

    ``bank_folder``: the generated folder of the bank to run instead of ``camp.model``'s (a
    calibrated variant, ``--constants``); the scenarios still name ``camp.model``.
    ``unit_folders``: for a fleet with ``[calibration]``, unit -> the generated folder of the
    bank calibrated on that unit (its runs use it); ``calibrations`` unit -> what the
    calibration found (recorded in the summary).

    Parameters
    ----------
    camp : Campaign
    out : path
        Output folder; rerun with the same folder to resume (completed runs are skipped).
    workers : int, optional
        Local worker processes (default: the CPUs available; 1 runs in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``): run there instead.
    executor : concurrent.futures.Executor, optional
        Any executor (takes precedence); its workers must be able to import ``runtime``.
    chunk : int, optional
        Runs per task (default: tasks of decreasing size, at most ``MAX_CHUNK`` runs, single
        runs at the end; the records do not depend on it).
    progress : bool, optional
        Force the progress bar on or off (default: on when stderr is a terminal).

    Returns
    -------
    dict
        The content of ``summary.json`` (with ``run_info``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    bank_data, det_data, bank_source = _bank_files(camp)
    model = bank_folder or camp.model
    manifest = load_manifest(model)
    cfg = parse_config(bank_data, manifest, bank_source)
    det = parse_detectors(det_data, manifest, cfg.residuals, bank_source)
    bank = Bank(model, cfg)               # builds (or finds) the libraries once, here
    truth = Truth(bank.truth_ref)
    plan = plan_runs(camp)
    generated = _generated_hashes(model, truth.model)
    if manifest.get("constants_file"):         # calibrated constants enter the identity
        generated["constants_file"] = manifest["constants_file"]
    if manifest.get("model_file"):             # so does a model file's (path, sha256)
        generated["model_file"] = manifest["model_file"]
    unit_banks = {}
    for u, folder in sorted((unit_folders or {}).items()):
        ub = Bank(folder, parse_config(bank_data, load_manifest(folder), bank_source))
        unit_banks[str(u)] = {"model": folder, "library": str(ub.library_path)}
        generated[f"unit_{u}"] = load_manifest(folder).get("constants_file")
    ident = campaign_identity(camp, plan, bank_data, det, generated)
    out.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(out / ".lock")
    try:
        id_path = out / IDENTITY
        if id_path.is_file():
            try:
                old = json.loads(id_path.read_text())
            except ValueError:
                old = {}
            if old.get("sha256") != ident:
                raise ScenarioError(f"{out}: holds results of another campaign ({old.get('name')!r}, "
                           f"sha256 {str(old.get('sha256'))[:12]}); this one is {camp.name!r} "
                           f"(sha256 {ident[:12]}). Use a new folder, or delete {out}",
                           field="out")
        else:
            write_json(id_path, {"name": camp.name, "source": camp.source, "sha256": ident,
                                 "runs": len(plan), "format": FORMAT})
        results = out / RESULTS
        done = read_results(results, truncate=True)
        pending = [s for s in plan if s["run"] not in done]
        job = {"key": ident, "model": model, "bank_data": bank_data,
               "bank_source": bank_source, "detector_config": det,
               "bank_library": str(bank.library_path), "truth_model": truth.model,
               "truth_library": str(truth.library_path), "unit_banks": unit_banks}
        t_run = time.perf_counter()
        info = _execute(job, pending, results, len(done), len(plan), workers=workers,
                        scheduler=scheduler, executor=executor, chunk=chunk, progress=progress)
        t_run = time.perf_counter() - t_run
        records = read_results(results)
    finally:
        lock.close()
    missing = [s["run"] for s in plan if s["run"] not in records]
    if missing:
        raise RuntimeError(f"internal: runs {missing[:10]} have no result in {results}")
    summary = summarize(camp, [records[s["run"]] for s in plan], bank, det, ident)
    if camp.units:
        summary["fleet"] = fleet_summary(camp, [records[s["run"]] for s in plan],
                                         calibrations or {}, bank.config.residuals.warmup_s)
    figures = roc_figures(summary, out)
    summary["roc_png"] = figures
    if camp.units:
        summary["fleet"]["png"] = fleet_figure(summary, out)
    write_text(out / "summary.md", summary_markdown(summary))
    write_text(out / "bank-designed.toml", designed_config_toml(summary, bank_data, bank_source))
    info.update({"wall_time_s": round(time.perf_counter() - t0, 3),
                 "runs_wall_time_s": round(t_run, 3), "host": socket.gethostname(),
                 "python": platform.python_version(), "numpy": np.__version__,
                 "runs_resumed": len(done), "runs_run": len(pending)})
    summary["run_info"] = info
    write_json(out / "summary.json", summary)
    return summary


def _cpu_info(cpu_s: float, stages: dict, runs: int) -> dict:
    """The runs' CPU time in the workers, in all and per run, and the part of it in the compiled
    truth and bank loops per run that completed its simulation (``run_info``)."""
    timed = stages.get("runs", 0)
    return {"runs_cpu_s": round(cpu_s, 3),
            "cpu_ms_per_run": round(1e3 * cpu_s / runs, 2) if runs else None,
            "stage_cpu_ms_per_run": ({k: round(1e3 * v / timed, 2)
                                      for k, v in sorted(stages.items()) if k != "runs"}
                                     if timed else None)}


def _execute(job, pending, results: Path, n_done: int, n_total: int, *, workers, scheduler,
             executor, chunk, progress) -> dict:
    bar = progress_bar(n_total, n_done, enabled=progress)
    app = Appender(results)
    client = None
    cpu, stages = 0.0, {}
    try:
        if not pending:
            return {"executor": "none (every run was done)", "workers": 0}
        if executor is None and scheduler is None and (workers or _default_workers()) == 1:
            for spec in pending:                 # in this process, written as each run ends
                lines, c, st = run_chunk_timed(job, [spec])
                app.write(lines)
                cpu += c
                _add(stages, st)
                bar.update(1)
            return {"executor": "serial", "workers": 1, **_cpu_info(cpu, stages, len(pending))}
        if executor is not None:
            ex, kind, n_w = executor, type(executor).__name__, workers
        elif scheduler is not None:
            from distributed import Client
            client = Client(scheduler, timeout="20s")
            ex = client.get_executor()
            n_w = len(client.scheduler_info().get("workers", {})) or 1
            kind = "dask"
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor
            n_w = workers or _default_workers()
            ex = ProcessPoolExecutor(max_workers=n_w,
                                     mp_context=multiprocessing.get_context("spawn"))
            kind = "process-pool"
        tasks = _chunks(pending, chunk) if chunk else _guided_chunks(pending, n_w or 2)
        futures = set()
        try:
            for ch in tasks:
                futures.add(ex.submit(run_chunk_timed, job, ch))
            while futures:
                finished, futures = wait(futures, return_when=FIRST_COMPLETED)
                for fut in finished:
                    lines, c, st = fut.result()
                    app.write(lines)
                    cpu += c
                    _add(stages, st)
                    bar.update(len(lines))
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
        finally:
            if executor is None and client is None:
                ex.shutdown(wait=True, cancel_futures=True)
        return {"executor": kind, "workers": n_w, "chunk": max(len(t) for t in tasks),
                "tasks": len(tasks),
                **_cpu_info(cpu, stages, len(pending))}
    finally:
        app.close()
        bar.close()
        if client is not None:
            client.close()
