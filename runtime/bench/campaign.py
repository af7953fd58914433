"""``ehafdd bench --campaign``: the shipped 1,000-run campaign on one worker, the local pool and a
local Dask cluster, in the same run (minutes: off by default).

Each executor runs the whole campaign into a fresh folder (``run_campaign``, no progress bar); the
row reports each one's wall time (``wall_time_s``: plan, runs, summary, figures; and
``runs_wall_time_s``: the runs alone), the efficiency of ``n`` workers against one,
``T_1 / (n T_n)`` of the runs, Dask against the pool, and whether ``summary.json`` is byte-identical
across the three once ``run_info`` (executor, times, host) is removed.  ``--quick`` runs the
40-run ``examples/campaign-small.toml`` instead.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

FULL_FILE = "campaign-1000.toml"
QUICK_FILE = "campaign-small.toml"
WORKERS = 2
# the Dask workers' settings docs/campaigns.md advises for a campaign (env: DASK_ + the key in
# upper case, "." -> "__"): no statistical profiler (it samples every worker thread's stack
# every 10 ms: 109 against 100 ms of CPU per run, the pool's 100.5), and the event loop's
# watchdog tick, the system monitor and the memory monitor woken less often (20 ms, 500 ms and
# 100 ms by default; each wake-up takes the GIL from the run: the part of a run's CPU outside
# its compiled loops 24.9 -> 21.3 ms, median wall -6 %, in six interleaved rounds of 200 runs)
DASK_WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}
TARGETS = {   # name: (comparison, goal, unit, description)
    "campaign_pool_s": ("<=", 20.0, "s", "1,000-run campaign, --workers 2"),
    "campaign_dask_efficiency": (">=", 0.9, "", "Dask, 2 workers, against one worker"),
    "campaign_dask_to_pool": ("<=", 1.1, "x", "Dask against the local pool"),
}


def examples_dir() -> Path | None:
    """``examples/`` of the source checkout (or ``$EHAFDD_EXAMPLES_DIR``), None if absent."""
    env = os.environ.get("EHAFDD_EXAMPLES_DIR")
    folder = Path(env) if env else Path(__file__).resolve().parents[2] / "examples"
    return folder if folder.is_dir() else None


def _comparable(folder: Path) -> str:
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("run_info", None)
    return json.dumps(summary, sort_keys=True)


def time_campaigns(quick: bool = False, workers: int = WORKERS) -> dict:
    """Run the campaign serially, on the pool and on a local Dask cluster; the campaign row."""
    from ..contract.loader import load_manifest
    from ..io.campaign_file import load_campaign, plan_runs
    from ..studies.campaign import run_campaign

    folder = examples_dir()
    name = QUICK_FILE if quick else FULL_FILE
    if folder is None or not (folder / name).is_file():
        return {"available": False, "reason": f"examples/{name} not found (run from a source "
                                              "checkout or set EHAFDD_EXAMPLES_DIR)"}
    camp = load_campaign(folder / name)
    out: dict = {"available": True, "file": f"examples/{name}", "workers": workers,
                 "load_average_before": list(os.getloadavg())}
    with tempfile.TemporaryDirectory(prefix="ehafdd-bench-campaign-") as tmp_s:
        tmp = Path(tmp_s)
        runs = {}
        info = run_campaign(camp, tmp / "serial", workers=1, progress=False)["run_info"]
        runs["serial"] = info
        info = run_campaign(camp, tmp / "pool", workers=workers, progress=False)["run_info"]
        runs["pool"] = info
        try:
            from distributed import LocalCluster
        except ImportError as exc:                     # pragma: no cover - a test dependency
            runs["dask"] = None
            out["dask_reason"] = f"dask.distributed is not installed: {exc}"
        else:
            import dask
            t0 = time.perf_counter()
            # the workers as docs/campaigns.md advises for a campaign's cluster
            with dask.config.set(DASK_WORKER_CONFIG), LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True,
                    dashboard_address=None) as cluster:
                out["dask_cluster_start_s"] = time.perf_counter() - t0
                out["dask_worker_config"] = dict(DASK_WORKER_CONFIG)
                info = run_campaign(camp, tmp / "dask", scheduler=cluster.scheduler_address,
                                    progress=False)["run_info"]
            runs["dask"] = info
        texts = {k: _comparable(tmp / k) for k, v in runs.items() if v is not None}
        out["summaries_identical"] = len(set(texts.values())) == 1
        out["compared"] = sorted(texts)
    out["load_average_after"] = list(os.getloadavg())
    plan = plan_runs(camp)
    T = load_manifest(camp.model)["T"]
    out["runs"] = len(plan)
    out["samples"] = sum(int(round(s["scenario"]["duration_s"] / T)) + 1 for s in plan)
    out["executors"] = {k: None if v is None else {
        "executor": v["executor"], "workers": v["workers"], "chunk": v.get("chunk"),
        "tasks": v.get("tasks"),
        "wall_s": v["wall_time_s"], "runs_s": v["runs_wall_time_s"],
        "runs_cpu_s": v.get("runs_cpu_s"), "cpu_ms_per_run": v.get("cpu_ms_per_run"),
        "stage_cpu_ms_per_run": v.get("stage_cpu_ms_per_run")}
        for k, v in runs.items()}
    t1 = runs["serial"]["runs_wall_time_s"]
    for k in ("pool", "dask"):
        v = runs.get(k)
        out[f"{k}_efficiency"] = None if v is None else t1 / (workers * v["runs_wall_time_s"])
    out["dask_to_pool"] = (None if runs.get("dask") is None else
                           runs["dask"]["runs_wall_time_s"] / runs["pool"]["runs_wall_time_s"])
    return out


def campaign_bounds(row: dict, bank_to_floor: float | None) -> dict | None:
    """What bounds the campaign row on this machine, from the same campaigns' own runs.

    Each worker timed its runs' compiled truth and bank loops (``stage_cpu_ms_per_run``, CPU of
    the thread that ran each).  ``compiled_s``: the pool's wall time of the runs if nothing but
    those loops cost anything and the runs spread perfectly over its workers; ``floor_s`` the
    same with the bank at the hand-written floor (the bank's part divided by ``bank_to_floor``
    of the same bench run); ``contention``: those loops' CPU per run on the pool against one
    worker alone -- what two processes computing at once cost each other here, in code without
    Python, allocation or messages, so its inverse estimates the best efficiency two workers
    reach against one (``efficiency_limit``; an estimate: the two runs are minutes apart, and the
    machine's speed may change between them).  None without the stage times."""
    ex = row.get("executors") or {}
    serial, pool = ex.get("serial"), ex.get("pool")
    if not serial or not pool or not serial.get("stage_cpu_ms_per_run") \
            or not pool.get("stage_cpu_ms_per_run"):
        return None
    st1, st2 = serial["stage_cpu_ms_per_run"], pool["stage_cpu_ms_per_run"]
    n, w = row["runs"], pool["workers"]
    compiled = 1e-3 * n * (st2["truth"] + st2["bank"]) / w
    floor = (None if not bank_to_floor else
             1e-3 * n * (st2["truth"] + st2["bank"] / bank_to_floor) / w)
    contention = (st2["truth"] + st2["bank"]) / (st1["truth"] + st1["bank"])
    return {"stage_cpu_ms_per_run_serial": st1, "stage_cpu_ms_per_run_pool": st2,
            "compiled_s": compiled, "floor_s": floor, "bank_to_floor": bank_to_floor,
            "contention": contention, "efficiency_limit": 1.0 / contention}


def add_campaign_row(res: dict, quick: bool) -> dict:
    """Time the campaigns and add their row and targets to the bench result ``res``."""
    row = time_campaigns(quick)
    res["campaign"] = row
    if not row["available"]:
        return res
    res["campaign_pool_s"] = row["executors"]["pool"]["wall_s"]
    # what one run costs (one worker's process CPU): the figure to read when the machine is shared
    res["campaign_cpu_ms_per_run"] = row["executors"]["serial"]["cpu_ms_per_run"]
    res["campaign_dask_efficiency"] = row["dask_efficiency"]
    res["campaign_dask_to_pool"] = row["dask_to_pool"]
    bounds = campaign_bounds(row, res.get("ratio_bank_to_floor"))
    row["bounds"] = bounds
    if bounds is not None:
        res["campaign_compiled_bound_s"] = bounds["compiled_s"]
        res["campaign_floor_bound_s"] = bounds["floor_s"]
        res["campaign_efficiency_limit_here"] = bounds["efficiency_limit"]
    for key, (op, goal, unit, text) in TARGETS.items():
        value = res.get(key)
        met = None if (value is None or quick) else (value <= goal if op == "<=" else
                                                     value >= goal)
        res["targets"].append({"name": key, "description": text, "goal": f"{op} {goal:g} {unit}",
                               "measured": value, "unit": unit, "met": met,
                               "note": "not checked: --quick runs the 40-run campaign"
                               if quick else None})
    if not row["summaries_identical"]:
        res["all_agree"] = False
        res["disagree"] = res.get("disagree", []) + ["campaign summaries"]
    return res


def format_campaign(row: dict | None) -> list[str]:
    """The campaign row of the printed report."""
    if not row:
        return []
    if not row["available"]:
        return [f"campaign: n/a ({row['reason']})"]
    lines = [f"campaign {row['file']} ({row['runs']:,} runs, {row['samples']:,} samples), "
             f"load average {row['load_average_before'][0]:.1f} before, "
             f"{row['load_average_after'][0]:.1f} after:"]
    for k, v in row["executors"].items():
        if v is None:
            lines.append(f"  {k:<7} n/a ({row.get('dask_reason')})")
            continue
        eff = row.get(f"{k}_efficiency")
        cpu = v.get("cpu_ms_per_run")
        lines.append(f"  {k:<7} {v['executor']:<13} {v['workers']} worker(s): "
                     f"{v['wall_s']:.2f} s wall ({v['runs_s']:.2f} s of runs"
                     + (f"; {cpu:.1f} ms of CPU per run" if cpu is not None else "") + ")"
                     + (f", efficiency {eff:.2f} against one worker" if eff is not None else ""))
    if row.get("dask_to_pool") is not None:
        lines.append(f"  Dask / pool: {row['dask_to_pool']:.2f}x; summaries (minus run_info) "
                     f"{'identical' if row['summaries_identical'] else 'DIFFER'} across "
                     f"{', '.join(row['compared'])}"
                     + ("; the Dask workers as docs/campaigns.md advises (no statistical "
                        "profiler; tick, system and memory monitors at 1 s, 5 s, 1 s)"
                        if row.get("dask_worker_config") else ""))
    b = row.get("bounds")
    if b:
        st = b["stage_cpu_ms_per_run_pool"]
        lines.append(
            f"  bound here: the pool's compiled truth and bank loops alone took {st['truth']:.1f} "
            f"+ {st['bank']:.1f} ms of CPU per run, {b['compiled_s']:.1f} s for the "
            f"{row['runs']:,} runs on {row['executors']['pool']['workers']} workers"
            + (f" ({b['floor_s']:.1f} s with the bank at the hand-written floor, "
               f"{b['bank_to_floor']:.2f}x below it)" if b["floor_s"] is not None else ""))
        s1 = b["stage_cpu_ms_per_run_serial"]
        lines.append(
            f"  two workers at once: those loops took {b['contention']:.2f}x the CPU per run of one "
            f"worker alone ({st['truth'] + st['bank']:.1f} against {s1['truth'] + s1['bank']:.1f} "
            f"ms, runs minutes apart): the best efficiency two workers reach here is about "
            f"{b['efficiency_limit']:.2f}")
    return lines


FLEET_FILE = "campaign-fleet.toml"
FLEET_TARGET_S = 600.0


def time_fleet(quick: bool = False, workers: int = WORKERS) -> dict:
    """``ehafdd bench --fleet``: the shipped fleet campaign (20 units calibrated one by one, then
    2,440 runs) end to end through the command line, as a user runs it: its wall time against
    the 10 minutes asked, and what it found.  ``--quick``: the same file cut to 2 units and 24
    runs.  The campaign runs in a subprocess (its calibrations are model-side: the CLI hands them
    to modelgen)."""
    folder = examples_dir()
    if folder is None or not (folder / FLEET_FILE).is_file():
        return {"available": False, "reason": f"examples/{FLEET_FILE} not found (run from a "
                                              "source checkout or set EHAFDD_EXAMPLES_DIR)"}
    text = (folder / FLEET_FILE).read_text()
    if quick:
        text = (text.replace("units = 20 ", "units = 2 ").replace("runs = 2200", "runs = 12")
                .replace("runs = 60", "runs = 3"))
    out: dict = {"available": True, "file": f"examples/{FLEET_FILE}", "quick": quick,
                 "workers": workers, "load_average_before": list(os.getloadavg())}
    wall, s, why = _run_campaign_text(FLEET_FILE, text, [], workers)
    out["wall_s"] = wall
    if s is None:
        out.update(available=False, reason=why)
        return out
    out["load_average_after"] = list(os.getloadavg())
    v = s["verdict"]["all"]["threshold"]
    out.update({"runs": s["runs"]["total"], "units": len(s["fleet"]["units"]),
                "calibrations_accepted": sum(1 for u in s["fleet"]["units"].values()
                                             if u["calibration"] and u["calibration"]["accepted"]),
                "correct_isolation": v["correct_isolation"], "false_alarms": v["false_alarms"],
                "fault_free_hours": v["fault_free_hours"],
                "runs_wall_s": s["run_info"]["runs_wall_time_s"]})
    return out


def _run_campaign_text(name: str, text: str, extra: list[str], workers: int
                       ) -> tuple[float, dict | None, str | None]:
    """Run a campaign file's ``text`` through the command line in a subprocess, as a user runs
    it: ``(wall seconds, summary or None, why not)``."""
    import subprocess
    import sys
    with tempfile.TemporaryDirectory(prefix="ehafdd-bench-campaign-") as tmp_s:
        tmp = Path(tmp_s)
        (tmp / name).write_text(text)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "runtime", "campaign", str(tmp / name),
                               "--out", str(tmp / "out"), "--workers", str(workers), *extra],
                              capture_output=True, text=True)
        wall = round(time.perf_counter() - t0, 2)
        if proc.returncode != 0:
            return wall, None, f"the campaign failed: {proc.stderr[-500:]}"
        return wall, json.loads((tmp / "out" / "summary.json").read_text()), None


HOURS_FILE = "campaign-hours.toml"
HOURS_BANK = "banks/eha-long-runs.toml"


def time_hours(quick: bool = False, workers: int = WORKERS) -> dict:
    """``ehafdd bench --hours``: the shipped hours campaign (2,200 fault-free runs of 5 s, 3 h of
    fault-free time) with the long-runs bank, end to end through the command line: its wall
    time, and the false alarms it found with their 95 % upper bound per hour.  ``--quick``: 22
    runs."""
    folder = examples_dir()
    if folder is None or not (folder / HOURS_FILE).is_file():
        return {"available": False, "reason": f"examples/{HOURS_FILE} not found (run from a "
                                              "source checkout or set EHAFDD_EXAMPLES_DIR)"}
    text = (folder / HOURS_FILE).read_text()
    if quick:
        text = text.replace("runs = 2200", "runs = 22")
    out: dict = {"available": True, "file": f"examples/{HOURS_FILE}", "quick": quick,
                 "bank": f"examples/{HOURS_BANK}", "workers": workers,
                 "load_average_before": list(os.getloadavg())}
    wall, s, why = _run_campaign_text(HOURS_FILE, text, ["--bank", str(folder / HOURS_BANK)],
                                      workers)
    out["wall_s"] = wall
    if s is None:
        out.update(available=False, reason=why)
        return out
    fa = s["statistics"]["threshold"]["false_alarms"]
    out.update({"runs": s["runs"]["total"], "fault_free_hours": fa["hours"],
                "false_alarms": fa["false_alarms"], "upper95_per_hour": fa["upper95_per_hour"],
                "runs_wall_s": s["run_info"]["runs_wall_time_s"],
                "load_average_after": list(os.getloadavg())})
    return out


def add_hours_row(res: dict, quick: bool) -> dict:
    """Time the hours campaign and add its row (and its target: no false alarm, a 95 % bound
    of at most 1 per hour) to ``res``; ``quick`` cuts it and the target is then not checked."""
    row = time_hours(quick)
    res["hours"] = row
    if row["available"]:
        res["hours_campaign_s"] = row["wall_s"]
        met = row["false_alarms"] == 0 and row["upper95_per_hour"] <= 1.0
        res["targets"].append({"name": "hours_false_alarms_upper95_per_hour", "description":
                               "fault-free hours with the long-runs bank: 95 % bound on false "
                               "alarms per hour", "goal": "0 false alarms, <= 1 per hour",
                               "measured": row["upper95_per_hour"], "unit": "per hour",
                               "met": None if quick else met,
                               "note": ("not checked: --quick cuts the campaign" if quick else
                                        f"{row['false_alarms']} in {row['fault_free_hours']} h, "
                                        f"{row['wall_s']:.0f} s wall")})
    return res


def format_hours(row: dict | None) -> list[str]:
    """The hours row as console lines."""
    if not row:
        return []
    if not row["available"]:
        return [f"hours: n/a ({row['reason']})"]
    return [f"hours {row['file']} --bank {row['bank']}{' (cut for --quick)' if row['quick'] else ''}"
            f": {row['runs']:,} runs, {row['fault_free_hours']} h fault-free, in "
            f"{row['wall_s']:.1f} s wall ({row['runs_wall_s']:.1f} s of runs) on {row['workers']} "
            f"workers, load average {row['load_average_before'][0]:.1f}: {row['false_alarms']} "
            f"false alarm(s), 95 % bound {row['upper95_per_hour']:.3g} per hour"]


def add_fleet_row(res: dict, quick: bool) -> dict:
    """Time the fleet campaign and add its row (and, when it ran, its target) to ``res``.

    ``quick`` cuts the fleet, and its target is then not checked. Returns ``res``.
    """
    row = time_fleet(quick)
    res["fleet"] = row
    if row["available"]:
        res["fleet_campaign_s"] = row["wall_s"]
        res["targets"].append({"name": "fleet_campaign_s", "description":
                               "the fleet campaign with per-unit calibration, --workers 2",
                               "goal": f"<= {FLEET_TARGET_S:g} s", "measured": row["wall_s"],
                               "unit": "s", "met": None if quick else
                               row["wall_s"] <= FLEET_TARGET_S,
                               "note": "not checked: --quick cuts the fleet" if quick else None})
    return res


def format_fleet(row: dict | None) -> list[str]:
    """The fleet row as console lines (none without a row; one line saying why when it did not
    run)."""
    if not row:
        return []
    if not row["available"]:
        return [f"fleet: n/a ({row['reason']})"]
    return [f"fleet {row['file']}{' (cut for --quick)' if row['quick'] else ''}: {row['units']} "
            f"units ({row['calibrations_accepted']} calibrations accepted), {row['runs']:,} runs "
            f"in {row['wall_s']:.1f} s wall ({row['runs_wall_s']:.1f} s of runs), load average "
            f"{row['load_average_before'][0]:.1f}; paper's test: correct isolation "
            f"{100 * (row['correct_isolation'] or 0):.1f} %, {row['false_alarms']} false alarm(s) "
            f"in {row['fault_free_hours']} h"]
