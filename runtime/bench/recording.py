"""``ehafdd bench --recording``: ``ehafdd diagnose`` of a long recording in every format against
the exported C replay tool on the same samples.

One fault-free 10 s recording at the model's rate (100 kHz for the EHA; ``--quick``: 1 s) is
simulated and written as CSV by ``study``'s writer, then -- from the same numbers -- as MAT,
Parquet, HDF5, TDMS and MDF4 by each format's own library.  The exported package's replay tool
(``<model>_replay REC.csv``, built at -O2) is the peer: in each round it runs on the CSV, then
``ehafdd diagnose`` (a fresh process, warm compile cache, the figure drawn as a user gets it)
on every format in turn, the order rotating between rounds, so a slow moment of the machine
hits a row and its peer alike.  A row's ratio is the median over the rounds of its time over
the replay tool's time in the same round; the peak RSS is the process's own (``wait4``).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DURATION_S = {False: 10.0, True: 1.0}
ROUNDS = {False: 3, True: 1}
TARGET_RATIO = 2.0
TARGET_RSS_MB = 300.0
FORMATS = ["csv", "csv --no-figures", "mat", "parquet", "hdf5", "tdms", "mdf"]
EXT = {"csv": ".csv", "mat": ".mat", "parquet": ".parquet", "hdf5": ".h5", "tdms": ".tdms",
       "mdf": ".mf4"}


def write_format(kind: str, path: Path, t: np.ndarray, names: list[str],
                 values: np.ndarray) -> Path:
    """Write a recording (time ``t`` (n,), channels ``values`` (n, len(names))) in ``kind``
    with that format's own library: MAT v5 (one column vector per channel, ``t`` among them),
    Parquet and HDF5 (one column or dataset per channel and ``t``), TDMS (waveform channels:
    ``wf_increment`` from the first step, no time channel), MDF4 (one channel group on a master
    channel ``t``)."""
    chans = {n: values[:, j] for j, n in enumerate(names)}
    if kind == "mat":
        import scipy.io
        scipy.io.savemat(path, {k: v.reshape(-1, 1) for k, v in {"t": t, **chans}.items()})
    elif kind == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.table({"t": t, **chans}), path)
    elif kind == "hdf5":
        import h5py
        with h5py.File(path, "w") as f:
            for k, v in {"t": t, **chans}.items():
                f.create_dataset(k, data=v)
    elif kind == "tdms":
        from nptdms import ChannelObject, TdmsWriter
        props = {"wf_increment": float(t[1] - t[0]), "wf_start_offset": float(t[0])}
        with TdmsWriter(path) as w:
            w.write_segment([ChannelObject("recording", k, v, properties=props)
                             for k, v in chans.items()])
    elif kind == "mdf":
        from asammdf import MDF, Signal
        mdf = MDF(version="4.10")
        mdf.append([Signal(v, t, name=k) for k, v in chans.items()])
        mdf.save(path, overwrite=True)
        mdf.close()
    else:
        raise ValueError(f"write_format: unknown format {kind!r}")
    return path


# A small process that forks the timed one: a child forked from this (large) process would
# start with its resident pages and report them as its own peak (Linux keeps the larger of the
# pre-exec and the post-exec high-water marks).  The launcher times from fork to exit.
LAUNCHER = """
import os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    fd = os.open(os.devnull, os.O_WRONLY)
    os.dup2(fd, 1)
    os.execvp(sys.argv[1], sys.argv[1:])
_, status, usage = os.wait4(pid, 0)
print(time.perf_counter() - t0, usage.ru_maxrss, os.waitstatus_to_exitcode(status))
"""


def _timed(cmd: list[str], env: dict | None = None) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of one process, which must exit 0."""
    proc = subprocess.run([sys.executable, "-S", "-c", LAUNCHER, *cmd], capture_output=True,
                          text=True, env=env, timeout=1800)
    try:
        wall, kib, rc = proc.stdout.split()
    except ValueError:
        raise RuntimeError(f"timing `{' '.join(cmd)}` failed: {proc.stderr.strip()[-500:]}") \
            from None
    if int(rc) != 0:
        raise RuntimeError(f"`{' '.join(cmd)}` exited {rc}: {proc.stderr.strip()[-500:]}")
    return float(wall), int(kib) / 1024.0


def _replay_tool(tmp: Path, model: str) -> Path:
    from ..contract.build import find_compiler
    from ..export.measure import STRICT, _run
    from ..export.package import export_package
    pkg = tmp / "pkg"
    export_package(pkg, model, conformance=False, measure=False)
    exe = tmp / f"{model}_replay"
    _run([find_compiler(), "-O2", *STRICT, "-I", str(pkg / "src"),
          str(pkg / "tools" / f"{model}_replay.c"), str(pkg / "src" / f"{model}_fdd.c"), "-lm",
          "-o", str(exe)])
    return exe


def bench_recording(quick: bool = False, model: str = "eha") -> dict:
    """Time ``ehafdd diagnose`` on one recording in every format against the replay tool.

    Returns
    -------
    dict
        ``duration_s``, ``samples``, ``rounds``, ``replay`` (``s`` per round, ``peak_rss_mb``)
        and ``rows``: per format ``file_mb``, ``s`` and ``ratio`` per round, ``ratio`` (the
        median), ``peak_rss_mb`` (the largest), ``diagnosis``; or ``reason`` when a format's
        library is missing.
    """
    from ..engine.bank import Bank
    from ..export.conformance import simulate_recording
    from ..io.recording import read_recording
    from .pipeline import _subprocess_env
    bank = Bank(model)
    names = bank.input_names + bank.measurement_names
    env = _subprocess_env()
    duration, rounds = DURATION_S[quick], ROUNDS[quick]
    with tempfile.TemporaryDirectory(prefix="ehafdd-bench-recording-") as tmp_s:
        tmp = Path(tmp_s)
        case = {"name": "bench-recording", "duration_s": duration, "seed": 1,
                "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}}
        csv = simulate_recording(case, bank, tmp / "rec.csv")
        rec = read_recording(csv, names, bank.T)
        files, rows = {"csv": csv}, {}
        for kind in FORMATS:
            base = kind.split()[0]
            if base not in files:
                try:
                    files[base] = write_format(base, tmp / f"rec{EXT[base]}", rec.t, names,
                                               rec.data)
                except ImportError as exc:
                    rows[kind] = {"reason": f"{exc.name} not installed: pip install "
                                            "'ehafdd[formats]'"}
                    continue
            rows[kind] = {"file_mb": files[base].stat().st_size / 2 ** 20, "s": [], "ratio": [],
                          "peak_rss_mb": []}
        exe = _replay_tool(tmp, bank.manifest["model"])
        cli = [sys.executable, "-m", "runtime", "diagnose"]
        _timed([*cli, str(csv), "--out", str(tmp / "warm"), "--model", model], env)  # caches
        replay = {"s": [], "peak_rss_mb": []}
        order = [k for k in FORMATS if "reason" not in rows[k]]
        for r in range(rounds):
            s, mb = _timed([str(exe), str(csv)])
            replay["s"].append(s)
            replay["peak_rss_mb"].append(mb)
            for kind in order[r % len(order):] + order[:r % len(order)]:
                base, *flags = kind.split()
                out = tmp / f"out-{base}{'-nf' if flags else ''}"
                s2, mb2 = _timed([*cli, str(files[base]), "--out", str(out), "--model", model,
                                  *flags], env)
                row = rows[kind]
                row["out"] = str(out)
                row["s"].append(s2)
                row["ratio"].append(s2 / s)
                row["peak_rss_mb"].append(mb2)
        for kind in order:
            row = rows[kind]
            res = json.loads((Path(row.pop("out")) / "result.json").read_text())
            row["diagnosis"] = res["diagnosis"]
            row["ratio_median"] = statistics.median(row["ratio"])
            row["s_median"] = statistics.median(row["s"])
            row["peak_rss_max_mb"] = max(row["peak_rss_mb"])
    return {"model": model, "duration_s": duration, "samples": int(len(rec.t)),
            "rate_hz": 1.0 / rec.period, "rounds": rounds, "replay": replay, "rows": rows,
            "replay_s_median": statistics.median(replay["s"]),
            "replay_peak_rss_mb": max(replay["peak_rss_mb"])}


def recording_targets(res: dict) -> list[dict]:
    """The target rows: the CSV's ratio to the replay tool and its peak RSS (checked only for
    the full 10 s recording), and that every other format is at least as fast as the CSV."""
    csv = res["rows"].get("csv", {})
    full = res["duration_s"] == DURATION_S[False]
    note = None if full else "not checked: --quick diagnoses a 1 s recording"
    ratio, rss = csv.get("ratio_median"), csv.get("peak_rss_max_mb")
    slower = [k for k, r in res["rows"].items() if "ratio_median" in r and k not in
              ("csv", "csv --no-figures") and csv and r["ratio_median"] > csv["ratio_median"]]
    return [
        {"name": "recording_csv_to_replay", "description": "diagnose 10 s 100 kHz CSV / C "
         "replay tool", "goal": f"<= {TARGET_RATIO:g} x", "measured": ratio, "unit": "x",
         "met": None if not full or ratio is None else ratio <= TARGET_RATIO, "note": note},
        {"name": "recording_csv_peak_rss_mb", "description": "peak RSS of that diagnose",
         "goal": f"<= {TARGET_RSS_MB:g} MiB", "measured": rss, "unit": "MiB",
         "met": None if not full or rss is None else rss <= TARGET_RSS_MB, "note": note},
        {"name": "recording_formats_not_slower", "description": "every other format at least "
         "as fast as CSV", "goal": "yes", "measured": None, "unit": "",
         "met": not slower, "note": ("slower: " + ", ".join(slower)) if slower else None}]


def format_recording(res: dict) -> str:
    """The printed rows of ``ehafdd bench --recording``."""
    lines = [f"ehafdd bench --recording: model {res['model']}, a {res['duration_s']:g} s "
             f"recording at {res['rate_hz']:,.0f} Hz ({res['samples']:,} samples), "
             f"{res['rounds']} round(s); peer: the exported C replay tool on the CSV, "
             f"{res['replay_s_median']:.3f} s, {res['replay_peak_rss_mb']:.0f} MiB",
             f"{'format':<18} {'file MiB':>9} {'diagnose s':>11} {'x replay':>9} "
             f"{'peak MiB':>9}  diagnosis"]
    for kind, r in res["rows"].items():
        if "reason" in r:
            lines.append(f"{kind:<18} {'n/a':>9}  {r['reason']}")
            continue
        spread = (f" ({min(r['ratio']):.2f}-{max(r['ratio']):.2f})" if len(r["ratio"]) > 1
                  else "")
        lines.append(f"{kind:<18} {r['file_mb']:>9.1f} {r['s_median']:>11.3f} "
                     f"{r['ratio_median']:>8.2f}x {r['peak_rss_max_mb']:>9.0f}  "
                     f"{r['diagnosis']}{spread}")
    lines.append("('x replay': diagnose time over the replay tool's in the same round, median "
                 "of the rounds (min-max); diagnose draws its figure unless --no-figures)")
    lines += ["", f"{'target':<58} {'goal':>10} {'measured':>12}  met"]
    for t in recording_targets(res):
        v = t["measured"]
        shown = "-" if v is None else f"{v:.2f} {t['unit']}"
        met = {True: "yes", False: "no", None: "-"}[t["met"]]
        lines.append(f"{t['description']:<58} {t['goal']:>10} {shown:>12}  {met}"
                     + (f"  ({t['note']})" if t["note"] else ""))
    return "\n".join(lines)
