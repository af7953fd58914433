"""Monte Carlo fault campaigns: many seeded scenarios drawn from one campaign file, run on a local
process pool or a Dask cluster, with detection, isolation and false-alarm statistics, ROC curves
and threshold design.

The campaign owns the plan (which runs, drawn from one numpy ``SeedSequence``), the executors, the
append-only results file (``runs.jsonl``, one line per run, written whole and fsync'ed, so a killed
campaign resumes where it stopped), and the summary (``summary.json``, ``summary.md``, ROC PNGs and
the designed bank configuration).  The work of one run is :func:`runtime.study.simulate` plus
:func:`runtime.detectors.evaluate_run`; workers receive library paths, configuration data and run
specifications (never ctypes handles) and build their ``Bank`` and ``Truth`` once.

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
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import savefig, write_json, write_text
from .bank import Bank
from .config import default_config_path, parse_config
from .detectors import (ALL_TESTS, TESTS, DetectorConfig, design_detectors, evaluate_run,
                        extended_dmatrix, parse_detectors, poisson_upper, predicted_rate,
                        tail_fit, wilson_interval)
from .diagnosis import NONE, UNKNOWN
from .errors import ConfigError, ScenarioError
from .loader import load_manifest
from .plant import draw_plant, parse_plant_draws
from .scenario import PARAMETER_TARGETS, SENSOR_TARGETS, parse_scenario
from .study import FINAL_WINDOW_S, simulate
from .tomlio import read_toml
from .truth import Truth

RESULTS = "runs.jsonl"
IDENTITY = "campaign.json"
FORMAT = 1
MAX_RUNS = 1_000_000
TOP_KEYS = ("name", "description", "seed", "duration_s", "model", "bank",
            "target_false_alarms_per_hour", "command", "fault_free", "fault", "plant")
FAULT_KEYS = ("name", "target", "mode", "runs", "start_s", "value", "scale", "ramp_s", "feedback",
              "command", "subset")
COMMAND_KEYS = ("offset_deg", "amplitude_deg", "omega_rad_s")
COMMAND_DEFAULT = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}
TEST_TITLES = {"threshold": "paper threshold", "cusum": "CUSUM", "glr": "windowed GLR",
               "nis": "NIS chi-square", "combined": "combined"}


# -- the campaign file ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """A drawn quantity: fixed (``lo == hi``), uniform on [lo, hi], log-uniform, or a choice."""

    lo: float
    hi: float
    log: bool = False
    choice: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        u = float(rng.random())                # one draw per quantity, fixed or not
        if self.choice:
            return float(self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)])
        if self.lo == self.hi:
            return self.lo
        if self.log:
            return float(self.lo * math.exp(u * math.log(self.hi / self.lo)))
        return float(self.lo + u * (self.hi - self.lo))

    def as_json(self):
        if self.choice:
            return {"choice": list(self.choice)}
        if self.lo == self.hi:
            return self.lo
        return {"min": self.lo, "max": self.hi, "log": self.log}


@dataclass(frozen=True)
class Group:
    """Runs of one kind: a fault class (target, mode, drawn magnitude and start), or fault-free."""

    name: str
    runs: int
    target: str | None = None
    mode: str | None = None
    start_s: Range | None = None
    value: Range | None = None
    scale: Range | None = None
    ramp_s: Range | None = None
    feedback: bool = False
    command: dict | None = None           # name -> Range
    subset: str | None = None
    where: str = "fault_free"             # the table it came from, for error messages


@dataclass(frozen=True)
class Campaign:
    name: str
    seed: int
    duration_s: float
    model: str
    bank: str | None                      # bank configuration path (None: the model's default)
    target_false_alarms_per_hour: float
    command: dict                         # name -> Range
    groups: tuple[Group, ...]
    description: str = ""
    source: str = "<dict>"
    plant: tuple = ()                     # runtime.plant.PlantDraw per [plant] key

    @property
    def n_runs(self) -> int:
        return sum(g.runs for g in self.groups)


def _err(msg: str) -> ScenarioError:
    return ScenarioError(msg)


def _number(where: str, v, *, positive=False, nonneg=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(f"{where}: expected a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _err(f"{where}: expected a finite number, got {v!r}")
    if positive and not x > 0:
        raise _err(f"{where}: expected a positive number, got {v!r}")
    if nonneg and x < 0:
        raise _err(f"{where}: expected a number >= 0, got {v!r}")
    return x


def _integer(where: str, v, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(f"{where}: expected an integer, got {v!r}")
    if v < lo:
        raise _err(f"{where}: expected an integer >= {lo}, got {v!r}")
    return v


def _keys(where: str, table, allowed) -> dict:
    if not isinstance(table, dict):
        raise _err(f"{where}: expected a table, got {table!r}")
    for k in table:
        if k not in allowed:
            raise _err(f"{where}.{k}: unknown key; expected one of {', '.join(allowed)}")
    return table


def parse_range(where: str, v, *, positive=False, nonneg=False) -> Range:
    """A number, ``[min, max]`` (uniform), ``{min, max, log = true}`` or ``{choice = [...]}``."""
    num = (lambda w, x: _number(w, x, positive=positive, nonneg=nonneg))
    if isinstance(v, list):
        if len(v) != 2:
            raise _err(f"{where}: expected a number or [min, max], got a list of {len(v)}")
        lo, hi = num(f"{where}[0]", v[0]), num(f"{where}[1]", v[1])
        log = False
    elif isinstance(v, dict):
        _keys(where, v, ("min", "max", "log", "choice"))
        if "choice" in v:
            if set(v) != {"choice"} or not isinstance(v["choice"], list) or not v["choice"]:
                raise _err(f"{where}.choice: expected a non-empty list of numbers (and no "
                           "other key)")
            ch = tuple(num(f"{where}.choice[{i}]", x) for i, x in enumerate(v["choice"]))
            return Range(min(ch), max(ch), False, ch)
        for k in ("min", "max"):
            if k not in v:
                raise _err(f"{where}.{k}: missing (a range table needs min and max)")
        lo, hi = num(f"{where}.min", v["min"]), num(f"{where}.max", v["max"])
        log = v.get("log", False)
        if not isinstance(log, bool):
            raise _err(f"{where}.log: expected true or false, got {log!r}")
        if log and not lo > 0:
            raise _err(f"{where}.min: a log-uniform range needs min > 0, got {lo}")
    else:
        lo = hi = num(where, v)
        log = False
    if hi < lo:
        raise _err(f"{where}: min {lo} is above max {hi}")
    return Range(lo, hi, log)


def _command(where: str, table, base: dict) -> dict:
    _keys(where, table, COMMAND_KEYS)
    out = dict(base)
    for k, v in table.items():
        out[k] = parse_range(f"{where}.{k}", v, nonneg=(k != "offset_deg"))
    return out


def parse_campaign(data: dict, source: str = "<dict>") -> Campaign:
    """Validate a campaign dict (as read from TOML); errors name the field."""
    w = source
    _keys(w, data, TOP_KEYS)
    name = data.get("name", Path(source).stem if source != "<dict>" else "campaign")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise _err(f"{w}: name: expected a non-empty string without slashes, got {name!r}")
    if "seed" not in data:
        raise _err(f"{w}: seed: missing (required: the campaign seed every run is drawn from)")
    seed = _integer(f"{w}: seed", data["seed"])
    duration = _number(f"{w}: duration_s", data.get("duration_s", 0.5), positive=True)
    if duration > 3600:
        raise _err(f"{w}: duration_s: {duration} s is longer than the 3600 s a run may last")
    model = data.get("model", "eha")
    if not isinstance(model, str) or not model.isidentifier():
        raise _err(f"{w}: model: expected a model name, got {model!r}")
    bank = data.get("bank")
    if bank is not None:
        if not isinstance(bank, str) or not bank:
            raise _err(f"{w}: bank: expected the path of a bank configuration TOML, got {bank!r}")
        p = Path(bank)
        if not p.is_absolute() and source != "<dict>":
            p = Path(source).parent / p
        bank = str(p)
    rate = _number(f"{w}: target_false_alarms_per_hour",
                   data.get("target_false_alarms_per_hour", 1.0), positive=True)
    base = {k: Range(v, v) for k, v in COMMAND_DEFAULT.items()}
    command = _command(f"{w}: command", data.get("command", {}), base)
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise _err(f"{w}: description: expected a string")
    groups = []
    ff = _keys(f"{w}: fault_free", data.get("fault_free", {}), ("runs", "command"))
    n_ff = _integer(f"{w}: fault_free.runs", ff.get("runs", 0))
    if n_ff:
        groups.append(Group("fault-free", n_ff,
                            command=_command(f"{w}: fault_free.command", ff.get("command", {}),
                                             command)))
    raw = data.get("fault", [])
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise _err(f"{w}: fault: expected [[fault]] tables, got {raw!r}")
    names = {"fault-free"}
    for i, f in enumerate(raw):
        fw = f"{w}: fault[{i}]"
        _keys(fw, f, FAULT_KEYS)
        for req in ("target", "mode", "runs", "start_s"):
            if req not in f:
                raise _err(f"{fw}.{req}: missing (required)")
        target, mode = f["target"], f["mode"]
        if target not in SENSOR_TARGETS + PARAMETER_TARGETS:
            raise _err(f"{fw}.target: expected one of "
                       f"{', '.join(SENSOR_TARGETS + PARAMETER_TARGETS)}; got {target!r}")
        runs = _integer(f"{fw}.runs", f["runs"], 1)
        start = parse_range(f"{fw}.start_s", f["start_s"], nonneg=True)
        if start.hi >= duration:
            raise _err(f"{fw}.start_s: up to {start.hi} s is not before the end of a run "
                       f"(duration_s = {duration}); start the fault earlier or run longer")
        value = parse_range(f"{fw}.value", f["value"]) if "value" in f else None
        scale = parse_range(f"{fw}.scale", f["scale"]) if "scale" in f else None
        ramp = parse_range(f"{fw}.ramp_s", f["ramp_s"], positive=True) if "ramp_s" in f else None
        if ramp is not None and mode != "ramp":
            raise _err(f"{fw}.ramp_s: only a parameter ramp (mode = 'ramp') has a ramp duration")
        if mode == "ramp" and ramp is None:
            raise _err(f"{fw}.ramp_s: a ramp needs ramp_s (seconds from start to the final value)")
        feedback = f.get("feedback", False)
        if not isinstance(feedback, bool):
            raise _err(f"{fw}.feedback: expected true or false, got {feedback!r}")
        subset = f.get("subset")
        if subset is not None and (not isinstance(subset, str) or not subset.isidentifier()):
            raise _err(f"{fw}.subset: expected a short identifier such as 'paper', got {subset!r}")
        gname = f.get("name", f"{target}-{mode}")
        if not isinstance(gname, str) or not gname:
            raise _err(f"{fw}.name: expected a non-empty string, got {gname!r}")
        if gname in names:
            if "name" in f:
                raise _err(f"{fw}.name: {gname!r} is used by another group; names must be unique")
            k = 2
            while f"{gname}-{k}" in names:
                k += 1
            gname = f"{gname}-{k}"
        names.add(gname)
        groups.append(Group(gname, runs, target, mode, start, value, scale, ramp, feedback,
                            _command(f"{fw}.command", f.get("command", {}), command), subset,
                            f"fault[{i}]"))
    n = sum(g.runs for g in groups)
    if n == 0:
        raise _err(f"{w}: no runs: give [fault_free] runs = N and/or [[fault]] tables with runs")
    if n > MAX_RUNS:
        raise _err(f"{w}: {n} runs is more than the {MAX_RUNS} a campaign may hold; split it")
    plant = parse_plant_draws(f"{w}: plant", data.get("plant"), parse_range)
    camp = Campaign(name, seed, duration, model, bank, rate, command, tuple(groups), desc, source,
                    plant)
    plan_runs(camp)                            # every drawn scenario must be valid: check now
    return camp


def load_campaign(path: str | Path) -> Campaign:
    return parse_campaign(read_toml(path, ScenarioError), str(path))


# -- the plan: one scenario per run, all drawn from the campaign seed -----------------------------

def run_seeds(seed: int, index: int) -> tuple[np.random.Generator, int]:
    """The draw generator and the noise seed of run ``index`` (independent streams).

    Run ``i`` owns ``SeedSequence(seed, spawn_key=(i,))``; its first child draws the scenario
    (start, magnitude, command), its second gives the truth's noise seed.  Nothing depends on
    which worker runs it or in what order.
    """
    draw, noise = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(2)
    rng = np.random.Generator(np.random.PCG64(draw))
    noise_seed = int(noise.generate_state(1, np.uint64)[0] >> np.uint64(1))
    return rng, noise_seed


def _plan_one(camp: Campaign, g: Group, index: int) -> dict:
    rng, noise_seed = run_seeds(camp.seed, index)
    spec = {"run": index, "group": g.name, "subset": g.subset, "target": g.target,
            "mode": g.mode, "seed": noise_seed}
    fault = None
    if g.target is not None:
        start = g.start_s.draw(rng)
        fault = {"target": g.target, "mode": g.mode, "start_s": start}
        if g.value is not None:
            fault["value"] = g.value.draw(rng)
        if g.scale is not None:
            fault["scale"] = g.scale.draw(rng)
        if g.ramp_s is not None:
            fault["end_s"] = min(start + g.ramp_s.draw(rng), camp.duration_s)
        if g.feedback:
            fault["feedback"] = True
    command = {k: g.command[k].draw(rng) for k in COMMAND_KEYS}
    spec["scenario"] = {"name": f"{camp.name}-{index:05d}", "duration_s": camp.duration_s,
                        "seed": noise_seed, "model": camp.model, "command": command,
                        "fault": [fault] if fault else []}
    if camp.plant:                             # drawn after the command: other draws unchanged
        spec["scenario"]["plant"] = draw_plant(camp.plant, rng)
    return spec


def plan_runs(camp: Campaign) -> list[dict]:
    """Every run of the campaign: index, group, noise seed and the scenario dict (validated)."""
    plan, i = [], 0
    for g in camp.groups:
        for _ in range(g.runs):
            spec = _plan_one(camp, g, i)
            try:
                parse_scenario(spec["scenario"], f"run {i}")
            except ScenarioError as exc:
                raise _err(f"{camp.source}: {g.where} ({g.name!r}): run {i} draws an invalid "
                           f"scenario: {exc}") from None
            plan.append(spec)
            i += 1
    return plan


# -- workers --------------------------------------------------------------------------------------

_WORKER_CACHE: dict = {}
_WORKER_LOCK = threading.Lock()


def _setup(job: dict):
    """The worker's Bank, Truth and detector configuration, built once per process and thread
    from the paths and data the parent shipped (ctypes handles do not pickle)."""
    key = (job["key"], threading.get_ident())
    with _WORKER_LOCK:
        hit = _WORKER_CACHE.get(key)
    if hit is not None:
        return hit
    manifest = load_manifest(job["model"])
    cfg = parse_config(job["bank_data"], manifest, job["bank_source"])
    lib = job["bank_library"] if Path(job["bank_library"]).is_file() else None
    bank = Bank(job["model"], cfg, library=lib)
    tlib = job["truth_library"] if Path(job["truth_library"]).is_file() else None
    truth = Truth(job["truth_model"], library=tlib)
    det = parse_detectors(job["detectors"], bank.manifest, cfg.residuals, job["bank_source"])
    with _WORKER_LOCK:
        _WORKER_CACHE[key] = (bank, truth, det)
    return bank, truth, det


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


def run_one(spec: dict, bank: Bank, truth: Truth, detectors: DetectorConfig) -> dict:
    """Simulate one planned run and evaluate every test: the run's record (deterministic)."""
    sc = parse_scenario(spec["scenario"], f"run {spec['run']}")
    f = sc.faults[0] if sc.faults else None
    rec = {"run": spec["run"], "group": spec["group"], "subset": spec["subset"],
           "seed": spec["seed"], "target": spec["target"], "mode": spec["mode"],
           "expected": sc.expected(), "start_s": f.start_s if f else None,
           "value": f.value if f else None, "scale": f.scale if f else None,
           "end_s": f.end_s if f else None,
           "command": [sc.command.offset_deg, sc.command.amplitude_deg, sc.command.omega_rad_s],
           "plant": sc.plant.as_table() or None}
    try:
        data = simulate(sc, bank, truth)
    except FloatingPointError as exc:          # the truth became non-finite: a result, not a crash
        rec["error"] = str(exc)
        return rec
    rec.update(evaluate_run(data, bank, detectors, sc.fault_start_s))
    rec["estimate_error"] = (_estimate_error(data, bank, f.target)
                             if f is not None and not f.is_sensor else None)
    rec["error"] = None
    return rec


def record_line(rec: dict) -> bytes:
    return (json.dumps(rec, sort_keys=True, separators=(",", ":"), allow_nan=False)
            + "\n").encode("utf-8")


def run_chunk(job: dict, specs: list[dict]) -> list[bytes]:
    """Worker entry point: run the specs in order; return one complete JSON line per run."""
    bank, truth, det = _setup(job)
    return [record_line(run_one(s, bank, truth, det)) for s in specs]


# -- the results file -----------------------------------------------------------------------------

def read_results(path: Path, truncate: bool = False) -> dict[int, dict]:
    """Completed runs by index.  A torn last line (a write cut short by a kill) is ignored and,
    with ``truncate``, cut off so the next append starts on a fresh line."""
    if not path.is_file():
        return {}
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if truncate and end < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(end)
            fh.flush()
            os.fsync(fh.fileno())
    done: dict[int, dict] = {}
    for line in data[:end].splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue                           # never written whole: the run is redone
        if isinstance(rec, dict) and isinstance(rec.get("run"), int):
            done.setdefault(rec["run"], rec)
    return done


class _Appender:
    """Append whole lines to the results file: one ``os.write`` per batch, then ``fsync``."""

    def __init__(self, path: Path):
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def write(self, lines: list[bytes]) -> None:
        buf = memoryview(b"".join(lines))
        while buf:
            n = os.write(self.fd, buf)
            buf = buf[n:]
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


class _Lock:
    """An exclusive lock on the output folder (two campaigns must not append to one file)."""

    def __init__(self, path: Path):
        self.fh = open(path, "a+")
        try:
            import fcntl
        except ImportError:                    # pragma: no cover (no fcntl: no lock)
            return
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise _err(f"{path.parent}: another campaign is writing to this folder; wait for it "
                       "or use another --out") from None

    def close(self) -> None:
        self.fh.close()


# -- progress -------------------------------------------------------------------------------------

class Progress:
    """A one-line progress bar on a terminal (``\\r``); silent when the stream is not a TTY."""

    def __init__(self, total: int, done: int = 0, stream=None, enabled: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = (self.stream.isatty() if hasattr(self.stream, "isatty") else False) \
            if enabled is None else enabled
        self.total, self.done, self.start_done = total, done, done
        self.t0 = time.monotonic()
        self.last = 0.0

    def update(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if self.enabled and (now - self.last > 0.1 or self.done >= self.total):
            self.last = now
            el = now - self.t0
            rate = (self.done - self.start_done) / el if el > 0 else 0.0
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            width = 30
            fill = int(width * self.done / self.total) if self.total else width
            bar = "#" * fill + "." * (width - fill)
            eta_s = f"{eta:5.0f} s" if math.isfinite(eta) else "    ? s"
            self.stream.write(f"\r[{bar}] {self.done}/{self.total} runs  {el:6.1f} s  "
                              f"eta {eta_s}")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


# -- running --------------------------------------------------------------------------------------

def _bank_files(camp: Campaign) -> tuple[dict, dict | None, str]:
    """The bank configuration data (without ``[detectors]``), the detectors table, its source."""
    path = Path(camp.bank) if camp.bank else default_config_path(camp.model)
    if camp.bank is None and not path.is_file():
        return {}, None, f"defaults for {camp.model}"
    data = read_toml(path, ConfigError)
    det = data.pop("detectors", None)
    return data, det, str(path)


def _generated_hashes(model: str, truth_model: str) -> dict:
    out = {}
    for m in (model, truth_model):
        man = load_manifest(m, verify=False)
        out[m] = man.get("files", {})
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


def _chunks(items: list, size: int) -> list[list]:
    return [items[i:i + size] for i in range(0, len(items), size)]


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                     # pragma: no cover
        return max(1, os.cpu_count() or 1)


def run_campaign(camp: Campaign, out: str | Path, *, workers: int | None = None,
                 scheduler: str | None = None, executor: Executor | None = None,
                 chunk: int | None = None, progress: bool | None = None,
                 bank_folder: str | None = None) -> dict:
    """Run (or resume) a campaign into ``out``; write and return the summary.

    ``bank_folder``: the generated folder of the bank to run instead of ``camp.model``'s (a
    calibrated variant, ``--constants``); the scenarios still name ``camp.model``.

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
        Runs per task (default: enough tasks for every worker to get several).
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
    bank = Bank(model, cfg)                    # builds (or finds) the libraries once, here
    truth = Truth(bank.manifest["truth"])
    plan = plan_runs(camp)
    generated = _generated_hashes(model, truth.model)
    if manifest.get("constants_file"):         # calibrated constants enter the identity
        generated["constants_file"] = manifest["constants_file"]
    ident = campaign_identity(camp, plan, bank_data, det, generated)
    out.mkdir(parents=True, exist_ok=True)
    lock = _Lock(out / ".lock")
    try:
        id_path = out / IDENTITY
        if id_path.is_file():
            try:
                old = json.loads(id_path.read_text())
            except ValueError:
                old = {}
            if old.get("sha256") != ident:
                raise _err(f"{out}: holds results of another campaign ({old.get('name')!r}, "
                           f"sha256 {str(old.get('sha256'))[:12]}); this one is {camp.name!r} "
                           f"(sha256 {ident[:12]}). Use a new --out, or delete {out}")
        else:
            write_json(id_path, {"name": camp.name, "source": camp.source, "sha256": ident,
                                 "runs": len(plan), "format": FORMAT})
        results = out / RESULTS
        done = read_results(results, truncate=True)
        pending = [s for s in plan if s["run"] not in done]
        job = {"key": ident, "model": model, "bank_data": bank_data,
               "bank_source": bank_source, "detectors": det_data,
               "bank_library": str(bank.library_path), "truth_model": truth.model,
               "truth_library": str(truth.library_path)}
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
    figures = roc_figures(summary, out)
    summary["roc_png"] = figures
    write_text(out / "summary.md", summary_markdown(summary))
    write_text(out / "bank-designed.toml", designed_config_toml(summary, bank_data, bank_source))
    info.update({"wall_time_s": round(time.perf_counter() - t0, 3),
                 "runs_wall_time_s": round(t_run, 3), "host": socket.gethostname(),
                 "python": platform.python_version(), "numpy": np.__version__,
                 "runs_resumed": len(done), "runs_run": len(pending)})
    summary["run_info"] = info
    write_json(out / "summary.json", summary)
    return summary


def _execute(job, pending, results: Path, n_done: int, n_total: int, *, workers, scheduler,
             executor, chunk, progress) -> dict:
    bar = Progress(n_total, n_done, enabled=progress)
    app = _Appender(results)
    client = None
    try:
        if not pending:
            return {"executor": "none (every run was done)", "workers": 0}
        if executor is None and scheduler is None and (workers or _default_workers()) == 1:
            for spec in pending:                 # in this process, written as each run ends
                app.write(run_chunk(job, [spec]))
                bar.update(1)
            return {"executor": "serial", "workers": 1}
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
        size = chunk or max(1, min(16, math.ceil(len(pending) / (6 * (n_w or 2)))))
        futures = set()
        try:
            for ch in _chunks(pending, size):
                futures.add(ex.submit(run_chunk, job, ch))
            while futures:
                finished, futures = wait(futures, return_when=FIRST_COMPLETED)
                for fut in finished:
                    lines = fut.result()
                    app.write(lines)
                    bar.update(len(lines))
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
        finally:
            if executor is None and client is None:
                ex.shutdown(wait=True, cancel_futures=True)
        return {"executor": kind, "workers": n_w, "chunk": size}
    finally:
        app.close()
        bar.close()
        if client is not None:
            client.close()


# -- statistics -----------------------------------------------------------------------------------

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


def _false_alarms(recs: list[dict], test: str, duration: float, warmup: float) -> dict:
    def block(rs):
        hours = sum(_stretch_s(r, duration, warmup) for r in rs) / 3600.0
        k = sum(1 for r in rs if r["tests"][test]["false_alarm"])
        return {"runs": len(rs), "false_alarms": k, "hours": _sig(hours),
                "per_hour": _sig(k / hours) if hours > 0 else None,
                "upper95_per_hour": _sig(poisson_upper(k, hours)) if hours > 0 else None}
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


def _peak_matrix(recs: list[dict], test: str, which: str) -> np.ndarray:
    rows = [[-np.inf if v is None else v for v in r["peaks"][test][which]] for r in recs]
    return np.array(rows, dtype=float).reshape(len(recs), -1)


def _roc(recs: list[dict], test: str, h: np.ndarray, hours: float, classes: list[str]) -> dict:
    """P(detect) and false alarms per hour over a common scale of the test's thresholds.

    ``false_alarms_per_hour`` counts the fault-free stretches whose peak exceeds the scaled
    thresholds; ``predicted_false_alarms_per_hour`` adds up each flag's tail model
    (:func:`runtime.detectors.predicted_rate`), which resolves rates below one per campaign.
    """
    faulty = [r for r in recs if r["target"] is not None]
    post = _peak_matrix(faulty, test, "post")
    pre = _peak_matrix(recs, test, "pre")
    cols = [[None if not np.isfinite(v) else float(v) for v in pre[:, j]]
            for j in range(pre.shape[1])]
    fits = [tail_fit(c, hours) if hours > 0 else None for c in cols]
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
                            for c, f, hj in zip(cols, fits, h))) if hours > 0 else None)
    return {"scale": [_r(s, 9) for s in scales], "p_detect": pd, "p_detect_by_class": by,
            "false_alarms_per_hour": fa, "predicted_false_alarms_per_hour": pfa}


def _test_thresholds(bank: Bank, det: DetectorConfig, xdm) -> dict[str, np.ndarray]:
    rc = bank.config.residuals
    dm = xdm.base
    n_e = len(dm.estimators)
    thr = {"threshold": np.repeat([rc.threshold[p] for p in dm.parameters], n_e).astype(float)}
    for t in ("cusum", "glr", "nis"):
        thr[t] = det.test(t).threshold.astype(float)
    return thr


def summarize(camp: Campaign, recs: list[dict], bank: Bank, det: DetectorConfig,
              ident: str) -> dict:
    """The campaign's statistics from its records (in run order); deterministic."""
    xdm = extended_dmatrix(bank.manifest)
    dm = xdm.base
    rc = bank.config.residuals
    errors = [r for r in recs if r.get("error")]
    good = [r for r in recs if not r.get("error")]
    order = [NONE] + list(dm.faults) + [t for t in SENSOR_TARGETS + PARAMETER_TARGETS
                                        if t not in dm.faults]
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
    design = design_detectors({t: tuple(columns[t]) for t in TESTS}, peaks, hours,
                              camp.target_false_alarms_per_hour, thr) if hours > 0 else {}
    faulty = [r for r in good if r["target"] is not None]
    design_out = {}
    for t, cols in design.items():
        h_new = np.array([_ceil_sig(cols[c]["threshold"]) for c in columns[t]])
        if t == "threshold":                    # the paper's test: one threshold per parameter
            n_e = len(dm.estimators)
            per_p = h_new.reshape(len(dm.parameters), n_e).max(axis=1)
            h_new = np.repeat(per_p, n_e)
        post = _peak_matrix(faulty, t, "post")
        pre = _peak_matrix(good, t, "pre")
        k_fa = int((pre > h_new).any(axis=1).sum())
        in_use = sum(cols[c]["predicted_per_hour_in_use"] for c in columns[t])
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
    if "threshold" in design_out:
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
            verdicts[name][test] = {
                "correct_isolation": iso,
                "correct_isolation_ci95": a["isolation"]["ci95"] if a else None,
                "false_alarms": fa["false_alarms"], "fault_free_hours": fa["hours"],
                "meets_99_percent_and_no_false_alarm":
                    bool(iso is not None and iso >= 0.99 and fa["false_alarms"] == 0)}
    return {
        "campaign": camp.name, "description": camp.description,
        "campaign_file": Path(camp.source).name, "sha256": ident,
        "model": bank.manifest["model"], "constants_file": bank.manifest.get("constants_file"),
        "bank_config": Path(bank.config.source).name if bank.config.source else None,
        "seed": camp.seed, "duration_s": camp.duration_s,
        "runs": {"total": len(recs), "fault_free": sum(1 for r in good if r["target"] is None),
                 "faulty": len(faulty), "failed": len(errors)},
        "failed_runs": [{"run": r["run"], "error": r["error"]} for r in errors],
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
    }


def _ceil_sig(x: float, n: int = 4) -> float:
    """Round up to ``n`` significant digits (a designed threshold never below its design)."""
    if x <= 0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - (n - 1)
    return math.ceil(x / 10.0 ** e - 1e-9) * 10.0 ** e


# -- outputs --------------------------------------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"internal: {v!r} has no TOML form here")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"internal: cannot write {type(v).__name__} as TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def to_toml(data: dict, prefix: str = "") -> str:
    """A small TOML writer for configuration dicts: scalars and lists first, then each nested
    dict as its own ``[table]``."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict)]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            out += f"\n[{name}]\n" + to_toml(v, name)
    return out


def designed_config_toml(summary: dict, bank_data: dict, bank_source: str) -> str:
    """The bank configuration with the designed thresholds written into it."""
    data = json.loads(json.dumps(bank_data))
    design = summary["design"]
    if not design:
        return f"# {summary['campaign']}: no fault-free time, nothing designed\n"
    data.setdefault("residuals", {})
    if "threshold" in design:
        data["residuals"]["threshold"] = dict(design["threshold"]["per_parameter"])
    st = summary["detector_settings"]
    dets = {"period_s": st["period_s"], "combine": summary["combine"],
            "nominal_false_alarms_per_hour": summary["target_false_alarms_per_hour"],
            "scale": dict(st["scale"])}
    extra = {"cusum": {"drift": st["cusum"]["drift"]}, "glr": {"window_s": st["glr"]["window_s"]},
             "nis": {"window_s": st["nis"]["window_s"]}}
    for t in ("cusum", "glr", "nis"):
        if t in design:
            dets[t] = {**extra[t], "persistence_s": st[t]["persistence_s"],
                       "threshold": {c: v["threshold"] for c, v in design[t]["columns"].items()}}
    data["detectors"] = dets
    head = (f"# Bank configuration designed by `ehafdd campaign` ({summary['campaign']}, "
            f"sha256 {summary['sha256'][:12]})\n"
            f"# from {Path(bank_source).name}: thresholds for "
            f"{summary['target_false_alarms_per_hour']} false alarm(s) per hour per test, from "
            f"{summary['fault_free_hours']} h of fault-free operation.\n"
            "# [detectors] is read by `ehafdd campaign` (bank = \"this file\").\n")
    return head + to_toml(data)


def _ms(x) -> str:
    return "-" if x is None else f"{x * 1e3:.1f}"


def _pct(p: dict | None) -> str:
    if not p or p["p"] is None:
        return "-"
    return f"{100 * p['p']:.1f} % ({p['k']}/{p['n']})"


def summary_markdown(s: dict) -> str:
    L = [f"# Campaign {s['campaign']}", "",
         f"{s['description']}" if s["description"] else "",
         f"Model `{s['model']}`, bank configuration `{s['bank_config']}`, campaign file "
         f"`{s['campaign_file']}` (sha256 `{s['sha256'][:12]}`), seed {s['seed']}, "
         f"{s['runs']['total']} runs of {s['duration_s']} s: {s['runs']['fault_free']} fault-free, "
         f"{s['runs']['faulty']} with a fault, {s['runs']['failed']} failed. Fault-free operating "
         f"time (fault-free runs and the time before each fault, after the warm-up): "
         f"{s['fault_free_hours']} h.", "",
         "Detection: a flag up at or after the fault start (delay from the start). Isolation: "
         "the final settled diagnosis equals the fault (delay: when it began to hold). False "
         "alarm: a flag before the fault start or in a fault-free run (counted once per run).", ""]
    L += ["## Verdict", "", "| runs | test | correct isolation | 95 % CI | false alarms | "
          "fault-free h | >= 99 % and none |", "|---|---|---|---|---|---|---|"]
    for name, tests in s["verdict"].items():
        for t, v in tests.items():
            ci = v["correct_isolation_ci95"]
            iso = "-" if v["correct_isolation"] is None else f"{100 * v['correct_isolation']:.1f} %"
            cis = "-" if not ci else f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"
            L.append(f"| {name} | {TEST_TITLES[t]} | {iso} | {cis} | "
                     f"{v['false_alarms']} | {v['fault_free_hours']} | "
                     f"{'yes' if v['meets_99_percent_and_no_false_alarm'] else 'no'} |")
    blocks = [("all runs", s["statistics"])] + [(f"subset `{k}` (and the fault-free runs)",
                                                 v["tests"]) for k, v in s["subsets"].items()]
    for title, blk in blocks:
        L += ["", f"## Per fault class: {title}", ""]
        for t in ALL_TESTS:
            b = blk[t]
            L += [f"### {TEST_TITLES[t]}", "",
                  "| class | runs | P(detect) | P(isolate) | first alarm right | detection "
                  "median / p95 [ms] | isolation median / p95 [ms] |",
                  "|---|---|---|---|---|---|---|"]
            for c, v in b["classes"].items():
                if "detection" not in v:
                    L.append(f"| {c} | {v['runs']} | - | clean {_pct(v['clean'])} | - | - | - |")
                    continue
                dd, di = v["detection_delay"], v["isolation_delay"]
                L.append(f"| {c} | {v['runs']} | {_pct(v['detection'])} | {_pct(v['isolation'])} "
                         f"| {_pct(v['first_alarm_correct'])} | {_ms(dd['median_s'])} / "
                         f"{_ms(dd['p95_s'])} | {_ms(di['median_s'])} / {_ms(di['p95_s'])} |")
            fa = b["false_alarms"]
            L += ["", f"False alarms: {fa['false_alarms']} in {fa['hours']} h "
                  f"({fa['per_hour']} per hour; 95 % upper bound {fa['upper95_per_hour']} per "
                  f"hour); fault-free runs only: {fa['fault_free_runs_only']['false_alarms']} in "
                  f"{fa['fault_free_runs_only']['hours']} h.", ""]
        if title == "all runs":
            L += ["### Per group (paper threshold / combined)", "",
                  "| group | runs | P(detect) | P(isolate) | isolation median / p95 [ms] | "
                  "combined P(isolate) | combined isolation median / p95 [ms] |",
                  "|---|---|---|---|---|---|---|"]
            for g, v in blk["threshold"]["groups"].items():
                c = blk["combined"]["groups"][g]
                if "detection" not in v:
                    L.append(f"| {g} | {v['runs']} | - | clean {_pct(v['clean'])} | - | "
                             f"clean {_pct(c['clean'])} | - |")
                    continue
                L.append(f"| {g} | {v['runs']} | {_pct(v['detection'])} | {_pct(v['isolation'])} | "
                         f"{_ms(v['isolation_delay']['median_s'])} / "
                         f"{_ms(v['isolation_delay']['p95_s'])} | {_pct(c['isolation'])} | "
                         f"{_ms(c['isolation_delay']['median_s'])} / "
                         f"{_ms(c['isolation_delay']['p95_s'])} |")
            L += ["", "## Confusion matrices (true fault x diagnosis)", ""]
            for t in ALL_TESTS:
                cm = blk[t]["confusion"]
                L += [f"### {TEST_TITLES[t]}", "",
                      "| true \\ diagnosis | " + " | ".join(cm["diagnosis"]) + " |",
                      "|---|" + "---|" * len(cm["diagnosis"])]
                for c, row in zip(cm["true"], cm["counts"]):
                    L.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
                L.append("")
    L += ["## D-matrix with the innovation columns", "",
          "| fault | " + " | ".join(s["dmatrix"]["columns"]) + " |",
          "|---|" + "---|" * len(s["dmatrix"]["columns"])]
    for f, row in s["dmatrix"]["rows"].items():
        L.append(f"| {f} | " + " | ".join(str(v) for v in row) + " |")
    L += ["", "## ROC curves", "",
          "P(detect) over the faulty runs against false alarms per hour of fault-free time, "
          "sweeping every threshold of a test by a common factor (1 = the thresholds in use).", ""]
    for t in TESTS:
        L.append(f"![{TEST_TITLES[t]}]({s['roc'][t]['png']})")
    L += ["", f"## Threshold design ({s['target_false_alarms_per_hour']} false alarm(s) per hour "
          "per test, shared equally by its flags)", "",
          "Written into `bank-designed.toml`. *empirical*: the target is within what the "
          "fault-free time resolves; *tail*: extrapolated with an exponential tail fitted to the "
          "largest fault-free peaks (more fault-free time would confirm it).", "",
          "| test | flag | in use | predicted false alarms / h in use | designed | method |",
          "|---|---|---|---|---|---|"]
    for t, d in s["design"].items():
        for c, v in d["columns"].items():
            L.append(f"| {TEST_TITLES[t]} | {c} | {s['tests'][t]['thresholds'][c]} | "
                     f"{v['predicted_per_hour_in_use']} | {v['threshold']} | {v['method']} |")
    L += ["", "| test | P(detect) in use | P(detect) designed | predicted false alarms / h in use "
          "| false alarms here at design |", "|---|---|---|---|---|"]
    for t, d in s["design"].items():
        pd = "-" if d["p_detect"] is None else f"{100 * d['p_detect']:.1f} %"
        pu = "-" if d["p_detect_in_use"] is None else f"{100 * d['p_detect_in_use']:.1f} %"
        L.append(f"| {TEST_TITLES[t]} | {pu} | {pd} | "
                 f"{d['predicted_false_alarms_per_hour_in_use']} | {d['false_alarms']} |")
    if s["failed_runs"]:
        L += ["", "## Failed runs", ""] + [f"- run {f['run']}: {f['error']}"
                                           for f in s["failed_runs"]]
    return "\n".join(L) + "\n"


def roc_figures(summary: dict, out: Path) -> list[str]:
    """One PNG per residual test: P(detect) per fault class and false alarms per hour over the
    threshold scale (left), and the ROC curve against the predicted false-alarm rate (right)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = summary["fault_free_hours"] or 0.0
    target = summary["target_false_alarms_per_hour"]
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    names = []
    for t in TESTS:
        roc = summary["roc"][t]
        lam = np.array(roc["scale"])
        mid = roc["scale"].index(1.0)
        curves = [("all faults", roc["p_detect"], "k", 2.0)]
        curves += [(c, v, colors[i % len(colors)], 1.2)
                   for i, (c, v) in enumerate(roc["p_detect_by_class"].items())]
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
        for label, y, col, lw in curves:
            if y[0] is None:
                continue
            a1.plot(lam, y, color=col, lw=lw, label=label)
            a1.plot(lam[mid], y[mid], "o", color=col, ms=4)
        a1.set_xscale("log")
        a1.set_xlabel("threshold scale (1 = thresholds in use)")
        a1.set_ylabel("P(detect)")
        a1.set_ylim(-0.02, 1.02)
        a1.grid(alpha=0.3)
        a1.legend(fontsize=7, loc="center left")
        tw = a1.twinx()
        emp = np.array([np.nan if not v else v for v in roc["false_alarms_per_hour"]], float)
        lo = 1e-4 * target                     # rates below this are not worth resolving
        pred = np.array([np.nan if not v else max(v, lo)
                         for v in roc["predicted_false_alarms_per_hour"]], float)
        tw.plot(lam, pred, color="0.45", ls="--", lw=1.0, label="predicted false alarms / h")
        tw.plot(lam, emp, "x", color="0.3", ms=3, label="observed false alarms / h")
        tw.axhline(target, color="tab:red", ls=":", lw=0.8, label=f"target {target:g} / h")
        tw.set_yscale("log")
        tw.set_ylim(bottom=0.5 * lo)
        tw.set_ylabel(f"false alarms per hour (clipped at {lo:g})")
        tw.legend(fontsize=7, loc="upper right")
        for label, y, col, lw in curves:
            if y[0] is None:
                continue
            a2.plot(pred, y, color=col, lw=lw, label=label)
            a2.plot(pred[mid], y[mid], "o", color=col, ms=4)
        a2.axvline(target, color="tab:red", ls=":", lw=0.8)
        if hours:
            a2.axvline(1.0 / hours, color="0.5", ls="--", lw=0.8,
                       label="one false alarm in the campaign")
        a2.set_xscale("log")
        a2.set_xlim(left=0.5 * lo)
        a2.set_xlabel("predicted false alarms per hour of fault-free time (tail model)")
        a2.set_ylabel("P(detect)")
        a2.set_ylim(-0.02, 1.02)
        a2.grid(alpha=0.3)
        a2.legend(fontsize=7, loc="lower right")
        fig.suptitle(f"{summary['campaign']}: {TEST_TITLES[t]} (dots: thresholds in use)",
                     fontsize=10)
        fig.tight_layout()
        savefig(fig, out / roc["png"])
        plt.close(fig)
        names.append(roc["png"])
    return names


# -- command line ---------------------------------------------------------------------------------

def cli_campaign(args) -> int:
    camp = load_campaign(args.config)
    folder = getattr(args, "model_folder", None)      # --constants: the calibrated variant
    if args.workers is not None and args.scheduler:
        print("ehafdd campaign: error: give --workers or --scheduler, not both", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"ehafdd campaign: error: --workers: expected an integer >= 1, got {args.workers}",
              file=sys.stderr)
        return 2
    try:
        s = run_campaign(camp, args.out, workers=args.workers, scheduler=args.scheduler,
                         bank_folder=folder)
    except ImportError as exc:
        print(f"ehafdd campaign: error: --scheduler needs dask.distributed ({exc}); "
              "install it with: pip install 'dask[distributed]'", file=sys.stderr)
        return 2
    except OSError as exc:
        if args.scheduler:
            print(f"ehafdd campaign: error: cannot reach the Dask scheduler at "
                  f"{args.scheduler!r}: {exc}", file=sys.stderr)
            return 2
        raise
    except Exception as exc:  # noqa: BLE001 -- a remote failure arrives as the cluster's own type
        if not args.scheduler:
            raise
        print(f"ehafdd campaign: error: the Dask cluster at {args.scheduler!r} failed: "
              f"{type(exc).__name__}: {exc}. The scheduler and every worker must import ehafdd "
              "(install it there, or put the checkout on PYTHONPATH); runs already recorded in "
              f"{args.out} are kept, rerun to resume", file=sys.stderr)
        return 1
    ri = s["run_info"]
    print(f"{s['campaign']}: {s['runs']['total']} runs ({ri['runs_run']} run now, "
          f"{ri['runs_resumed']} already done) in {ri['wall_time_s']:.1f} s on "
          f"{ri['executor']} x {ri['workers']}")
    for name, tests in s["verdict"].items():
        for t in ("threshold", "combined"):
            v = tests[t]
            iso = "-" if v["correct_isolation"] is None else f"{100 * v['correct_isolation']:.1f} %"
            print(f"  {name:>8} {TEST_TITLES[t]:>16}: correct isolation {iso}, "
                  f"{v['false_alarms']} false alarm(s) in {v['fault_free_hours']} h")
    out = Path(args.out)
    print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, {out / 'bank-designed.toml'} "
          f"and {len(s['roc_png'])} ROC PNGs")
    return 0
