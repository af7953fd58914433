"""The pipeline rows of ``ehafdd bench``: the compiled truth alone, a fault-free study in
process (truth + bank + evaluation) in rounds with its two stages alone and together, ``ehafdd
study`` end to end in a subprocess (with and without the recording), the peak RSS of a long
study, and ``ehafdd generate`` plus the compile of the model from scratch."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..contract.build import build_library
from ..contract.loader import generated_dir
from ..engine.bank import Bank
from ..engine.truth import Truth
from .measure import COMMAND, MODEL, SEED, _timed, bench_data, summary


def _scenario_toml(duration_s: float) -> str:
    return (f'name = "bench-fault-free"\ndescription = "ehafdd bench: fault-free study"\n'
            f'duration_s = {duration_s!r}\nseed = {SEED}\nmodel = "{MODEL}"\n[command]\n'
            f"offset_deg = {COMMAND[0]!r}\namplitude_deg = {COMMAND[1]!r}\n"
            f"omega_rad_s = {COMMAND[2]!r}\n")


def _subprocess_env(**extra: str) -> dict[str, str]:
    """Our environment with this runtime's parent folder first on PYTHONPATH (``-m runtime``)."""
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def _cli(args: list[str], **env: str) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "runtime", *args], capture_output=True,
                          text=True, timeout=1800, env=_subprocess_env(**env))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"`ehafdd {' '.join(args)}` exited {proc.returncode}:\n"
                           f"{proc.stderr.strip()[-2000:]}")
    return wall, proc


def time_pipeline(bank: Bank, truth: Truth, duration_s: float, repeats: int) -> dict:
    """The study in process (:func:`runtime.studies.simulate.simulate` and its result: truth, bank,
    evaluation), in rounds interleaved with its two compiled stages timed over as many samples
    as the study has (its own fault-free data): the truth alone, the bank's C loop alone (as in
    its C-loop row) and both at once on two threads (both calls release the GIL).  Each round's efficiency is max(truth,
    bank) per sample over the study's per sample, so a change of the machine's speed between
    rounds (this VM's swings by 2x within minutes) hits both sides of a ratio alike.
    ``together / max(alone)`` is what running two loops at once costs on this machine: the best
    efficiency a two-thread pipeline reaches here is its inverse."""
    import threading

    from ..io.scenario import parse_scenario
    from ..studies.result import result_dict
    from ..studies.simulate import simulate

    data = {"name": "bench-fault-free", "duration_s": duration_s, "seed": SEED, "model": MODEL,
            "command": dict(zip(("offset_deg", "amplitude_deg", "omega_rad_s"), COMMAND))}
    scenario = parse_scenario(data, "ehafdd bench")
    n = int(round(duration_s / bank.T)) + 1
    u, y = bench_data(n, bank, truth)
    big = n + 1
    out: dict = {}

    def truth_stage():
        carry = truth.start(np.random.SeedSequence(SEED))
        truth.run(carry, n, COMMAND, keep_truth=False)

    def bank_stage():
        bank.run(u, y, decimate=big, keep_P=False, keep_nu=False)

    def together() -> None:
        start = threading.Barrier(2)
        err: list[BaseException] = []

        def go(fn):
            try:
                start.wait()
                fn()
            except BaseException as exc:          # re-raised in the caller's thread
                err.append(exc)
        th = threading.Thread(target=go, args=(truth_stage,))
        th.start()
        go(bank_stage)
        th.join()
        if err:
            raise err[0]

    def study():
        c0 = _process_cpu_s()
        t0 = time.perf_counter()
        sd = simulate(scenario, bank, truth)
        out["res"] = result_dict(scenario, bank, sd, None, time.perf_counter() - t0)
        out["wall"] = time.perf_counter() - t0
        out["cpu"] = _process_cpu_s() - c0
        out["stages"] = sd.stage_cpu_s

    for fn in (truth_stage, bank_stage, together):   # warm-up
        fn()
    ns: dict[str, list[float]] = {"truth": [], "bank": [], "together": []}
    walls, cpus, in_study = [], [], []
    keys = ["truth", "bank", "together", "study"]
    runs = {"truth": truth_stage, "bank": bank_stage, "together": together, "study": study}
    for rep in range(repeats):
        for key in keys[rep % 4:] + keys[:rep % 4]:
            t, _ = _timed(runs[key])
            if key == "study":
                walls.append(out["wall"])
                cpus.append(out["cpu"])
                in_study.append(max(out["stages"].values()) / out["wall"])
            else:
                ns[key].append(t / n)
    res = out["res"]
    samples = int(res["samples"])
    per_round = [max(a, b) / (w * 1e9 / samples)
                 for a, b, w in zip(ns["truth"], ns["bank"], walls)]
    slow = [t / max(a, b) for t, a, b in zip(ns["together"], ns["truth"], ns["bank"])]
    med = {k: statistics.median(v) for k, v in ns.items()}
    return {"duration_s": duration_s, "samples": samples, "wall_s": summary(walls),
            # CPU time of the process (both threads): wall ~ cpu / 2 when two cores are free
            "cpu_s": summary(cpus), "load_average": list(os.getloadavg()),
            "diagnosis": res["diagnosis"], "false_alarm": res["false_alarm"],
            "x_realtime": duration_s / statistics.median(walls),
            "efficiency_per_round": summary(per_round),
            # the study's own slower compiled stage (its thread's CPU in that very run, the bank
            # with its flags and histories) over its wall time: what the study spends beside it
            "efficiency_in_study": summary(in_study),
            "stages_together": {
                "samples": n, "truth_ns": summary(ns["truth"]), "bank_ns": summary(ns["bank"]),
                "together_ns": summary(ns["together"]),
                "slowdown": med["together"] / max(med["truth"], med["bank"]),
                "slowdown_per_round": summary(slow)}}


def _process_cpu_s() -> float:
    import resource
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def time_truth(truth: Truth, n: int, repeats: int) -> list[float]:
    """ns per sample of the compiled truth simulation, one figure per repeat.

    Each repeat starts the truth afresh from the benchmark seed and runs ``n`` samples of the
    benchmark command without keeping the truth's history.
    """
    out = []
    for _ in range(repeats):
        carry = truth.start(np.random.SeedSequence(SEED))
        ns, _ = _timed(lambda: truth.run(carry, n, COMMAND, keep_truth=False))
        out.append(ns / n)
    return out


def time_study_cli(duration_s: float, repeats: int, tmp: Path) -> dict:
    """``ehafdd study`` end to end in a subprocess (warm cache), with and without the recording."""
    scen = tmp / "bench-fault-free.toml"
    scen.write_text(_scenario_toml(duration_s))
    _cli(["study", str(scen), "--out", str(tmp / "warm"), "--no-figures", "--no-recording",
          "--no-html"])
    plain, rec = [], []
    for r in range(repeats):
        w, _ = _cli(["study", str(scen), "--out", str(tmp / f"s{r}"), "--no-figures",
                     "--no-recording", "--no-html"])
        plain.append(w)
        w, _ = _cli(["study", str(scen), "--out", str(tmp / f"r{r}"), "--no-figures",
                     "--no-html"])
        rec.append(w)
        shutil.rmtree(tmp / f"r{r}", ignore_errors=True)      # the CSV is large
    return {"duration_s": duration_s, "no_recording_s": summary(plain),
            "recording_s": summary(rec)}


def study_peak_rss(duration_s: float, tmp: Path) -> dict:
    """Peak resident memory of ``ehafdd study`` (no figures, recording or HTML report) in its
    own process."""
    scen = tmp / "bench-memory.toml"
    scen.write_text(_scenario_toml(duration_s))
    if not hasattr(os, "wait4"):
        return {"duration_s": duration_s, "peak_rss_mb": None, "reason": "os.wait4 unavailable"}
    with open(tmp / "memory.log", "w+") as log:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "runtime", "study", str(scen), "--out",
                                 str(tmp / "memory"), "--no-figures", "--no-recording",
                                 "--no-html"],
                                stdout=log, stderr=subprocess.STDOUT, env=_subprocess_env())
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            log.seek(0)
            raise RuntimeError(f"the {duration_s:g} s memory study exited {proc.returncode}:\n"
                               f"{log.read()[-2000:]}")
    # ru_maxrss is in KiB on Linux, bytes on macOS
    kib = usage.ru_maxrss / 1024 if sys.platform == "darwin" else usage.ru_maxrss
    return {"duration_s": duration_s, "peak_rss_mb": kib / 1024, "wall_s": wall}


def regenerate_compile(tmp: Path) -> dict:
    """``ehafdd generate --model eha`` into a fresh folder, then compile it into a fresh cache."""
    out = tmp / "generated"
    t0 = time.perf_counter()
    _cli(["generate", "--model", MODEL, "--out", str(out)])
    t_gen = time.perf_counter() - t0
    folder = out / MODEL
    manifest = json.loads((folder / "manifest.json").read_text())
    old = os.environ.get("EHAFDD_CACHE_DIR")
    os.environ["EHAFDD_CACHE_DIR"] = str(tmp / "fresh-cache")
    try:
        t0 = time.perf_counter()
        lib = build_library(MODEL, folder, manifest["library"]["sources"])
        t_cc = time.perf_counter() - t0
    finally:
        if old is None:
            del os.environ["EHAFDD_CACHE_DIR"]
        else:
            os.environ["EHAFDD_CACHE_DIR"] = old
    committed = generated_dir() / MODEL
    same = all((committed / p.name).is_file() and (committed / p.name).read_bytes()
               == p.read_bytes() for p in folder.iterdir() if p.is_file())
    return {"generate_s": t_gen, "compile_s": t_cc, "total_s": t_gen + t_cc,
            "library_bytes": lib.stat().st_size, "matches_committed": same}
