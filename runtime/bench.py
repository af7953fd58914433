"""``ehafdd bench``: how fast the generated EKF bank and the full pipeline run, against peers.

One process, one data set: a noisy fault-free closed-loop run of the truth model
(``eha_truth``, command 0.5 + 0.5 sin(18 t) deg, seed 1).  On it this module times

* the generated bank in its C loop (``Bank.run`` over all N samples, no histories), and E1 alone;
* the floor: the same bank written by hand in C, specialised to the model's sparsity
  (``benchmarks/floor_eha.c`` of a source checkout: benchmark code, not product code), compiled
  with the runtime's own flags by :func:`runtime.contract.build.build_library`; the same two loads;
* the per-step peers, each over a shorter slice: one ctypes call of ``<m>_bank_run`` per sample
  (the call overhead), ``Bank.run`` per sample (the Python API), the generated step functions
  called through ``casadi.external`` (``casadi.Function`` per step), a plain numpy EKF and
  filterpy's ``ExtendedKalmanFilter``;
* the pipeline: the truth alone, a 10 s fault-free study in process (truth + bank + evaluation,
  :func:`runtime.studies.study.simulate`), ``ehafdd study`` end to end in a subprocess with and without the
  recording (warm compile cache), the peak RSS of a 100 s study, and ``ehafdd generate`` plus the
  compile of the EHA model from scratch.

Every method's estimates are compared with the generated bank's (scaled states relative to
``max(|z|, 1e-3)``, covariances on the scale of the standard deviations, as in
tests/codegen/test_reference_ekf.py); the command exits 1 when one disagrees.  Timings are medians
over repeats with their spread; the measured/target table marks what is met.  The numbers are
this machine's; the ratios, measured in the same run, are what carries between machines.

Units: "ns per sample" is the time to process one 10 us sample with the whole bank (E1, E2, E3);
rows marked E1 process one sample with E1 only.  A per-step peer's bank time is the sum of its
three estimators' times.

This module is longer than the others (~800 lines) for a reason: it is one concept, the benchmark
harness -- the timers, the agreement checks and the report of every row are one table's parts and
read best together.  The peers themselves are benchmark code outside the product
(``benchmarks/eha_peers.py``, ``benchmarks/floor_eha.c``).
"""

from __future__ import annotations

import gc
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .engine.bank import Bank
from .contract.build import CFLAGS, build_library, compiler_version, find_compiler
from .errors import BuildError
from .contract.loader import bind, c_ptr, generated_dir
from .engine.truth import Truth
from .io.scenario import PAPER_COMMAND

MODEL = "eha"
COMMAND = PAPER_COMMAND.as_tuple()
SEED = 1
TOL = 1e-9                       # agreement with the generated bank (scaled, relative)
FLOOR_Z = 1e-3                   # below this a scaled state is compared in absolute terms

FULL = {"n": 100_000, "repeats": 7, "n_py": 2_000, "py_repeats": 5, "study_s": 10.0,
        "study_repeats": 9, "cli_repeats": 3, "memory_study_s": 100.0,
        "pairs": 61, "pair_n": 20_000}
QUICK = {"n": 10_000, "repeats": 2, "n_py": 300, "py_repeats": 2, "study_s": 1.0,
         "study_repeats": 2, "cli_repeats": 1, "memory_study_s": 1.0,
         "pairs": 11, "pair_n": 5_000}

TARGETS = {   # name: (comparison, goal, unit, description)
    "ratio_bank_to_floor": ("<=", 1.3, "x", "bank within 1.3x of the hand-written floor"),
    "ratio_filterpy_to_bank": (">=", 300.0, "x", "bank >= 300x faster than filterpy (same work)"),
    "ratio_filterpy_e1_step_to_bank": (">=", 300.0, "x",
                                       "the same, one filterpy E1 step against a bank sample"),
    "pipeline_x_realtime": (">=", 100.0, "x", "full pipeline >= 100x real time"),
    "pipeline_efficiency": (">=", 0.8, "", "pipeline: max(truth, bank) / pipeline per sample"),
    "study_cli_s": ("<=", 1.0, "s", "10 s study end to end, no recording, warm cache"),
    "study_cli_recording_s": ("<=", 3.0, "s", "10 s study end to end with the recording"),
    "regenerate_compile_s": ("<=", 5.0, "s", "regenerate + compile the EHA model from scratch"),
    "study_100s_peak_rss_mb": ("<=", 500.0, "MiB", "peak RSS of a 100 s study"),
}

# -- results ------------------------------------------------------------------------------------

@dataclass
class Method:
    """One timed method: ``ns`` per repeat (ns per sample of its ``work``)."""

    key: str
    label: str
    work: str                      # "bank" (E1 + E2 + E3 per sample) or "E1"
    steps: int = 0                 # samples per timed repeat
    ns: list[float] = field(default_factory=list)
    agree: dict | None = None      # {"z": err, "P": err, "ok": bool, "over": samples}
    reason: str | None = None      # why it is unavailable (then ns is empty)
    note: str | None = None
    final_z: np.ndarray | None = None   # the last estimate (for peers without histories)

    @property
    def available(self) -> bool:
        """Whether the method ran (it has timings; otherwise ``reason`` says why not)."""
        return bool(self.ns)

    @property
    def median(self) -> float | None:
        """Median ns per sample over the repeats (None when the method did not run)."""
        return statistics.median(self.ns) if self.ns else None


def summary(values) -> dict | None:
    """Median, min, max and quartiles of a list of measurements (None when empty)."""
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "min": float(a.min()), "max": float(a.max()),
            "q1": float(q1), "q3": float(q3), "n": int(a.size),
            "values": [float(v) for v in a]}


def rel_state(z, z_ref) -> float:
    """Worst ``|z - z_ref| / max(|z_ref|, 1e-3)`` over scaled states (NaN counts as infinite)."""
    z, z_ref = np.asarray(z, float), np.asarray(z_ref, float)
    err = np.abs(z - z_ref) / np.maximum(np.abs(z_ref), FLOOR_Z)
    return float(np.max(np.where(np.isfinite(err), err, np.inf))) if err.size else 0.0


def rel_cov(P, P_ref) -> float:
    """Worst ``|P_ij - P_ref_ij| / sqrt(P_ref_ii P_ref_jj)``."""
    P, P_ref = np.asarray(P, float), np.asarray(P_ref, float)
    d = np.sqrt(np.einsum("...ii->...i", P_ref))
    err = np.abs(P - P_ref) / (d[..., :, None] * d[..., None, :])
    return float(np.max(np.where(np.isfinite(err), err, np.inf))) if err.size else 0.0


def agreement(z, z_ref, P=None, P_ref=None, over: int = 0) -> dict:
    """Agreement of a method's estimates (and covariances) with the reference's.

    Parameters
    ----------
    z, z_ref : ndarray
        Scaled estimates of the method and of the reference, the same shape.
    P, P_ref : ndarray, optional
        Their covariances (None: not compared).
    over : int
        Samples over which the method ran past the reference (reported, not compared).

    Returns
    -------
    dict
        ``z`` (:func:`rel_state`), ``P`` (:func:`rel_cov` or None), ``over_samples`` and ``ok``
        (both errors within ``TOL``).
    """
    out = {"z": rel_state(z, z_ref), "P": None if P is None else rel_cov(P, P_ref),
           "over_samples": int(over)}
    out["ok"] = out["z"] <= TOL and (out["P"] is None or out["P"] <= TOL)
    return out


def _progress(msg: str) -> None:
    """A progress line on a terminal; quiet in CI and when piped."""
    if sys.stderr.isatty():
        print(f"bench: {msg}", file=sys.stderr, flush=True)


# -- data -----------------------------------------------------------------------------------------

def bench_data(n: int, bank: Bank, truth: Truth) -> tuple[np.ndarray, np.ndarray]:
    """A noisy fault-free closed-loop truth run: ``u (n, n_u)``, ``y (n, n_y)``, SI."""
    carry = truth.start(np.random.SeedSequence(SEED))
    rec, _ = truth.run(carry, n, COMMAND, keep_truth=False)
    cols = truth.columns
    u = np.ascontiguousarray(rec[:, [cols.index(c) for c in bank.input_names]])
    y = np.ascontiguousarray(rec[:, [cols.index(c) for c in bank.measurement_names]])
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise RuntimeError("internal: the benchmark's truth run produced non-finite samples")
    return u, y


# -- the hand-written floor ---------------------------------------------------------------------

def benchmarks_dir() -> Path:
    """``$EHAFDD_BENCHMARKS_DIR``, else ``benchmarks/`` of the source checkout."""
    env = os.environ.get("EHAFDD_BENCHMARKS_DIR")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "benchmarks"


def load_peers():
    """The hand-written peers (``benchmarks/eha_peers.py``: numpy and filterpy EKFs, the C floor),
    imported by path; ``FileNotFoundError`` without a source checkout."""
    import importlib.util
    path = benchmarks_dir() / "eha_peers.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the peers are benchmark code of a source "
                                "checkout (set EHAFDD_BENCHMARKS_DIR to its benchmarks/)")
    if "ehafdd_eha_peers" in sys.modules:
        return sys.modules["ehafdd_eha_peers"]
    spec = importlib.util.spec_from_file_location("ehafdd_eha_peers", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["ehafdd_eha_peers"] = module
    spec.loader.exec_module(module)
    return module


def floor_bank(bank: Bank):
    """The hand-written floor for ``bank`` (see :func:`load_peers`)."""
    return load_peers().FloorBank(bank, build_library, c_ptr)


# -- casadi.Function per step ---------------------------------------------------------------------

def casadi_steps(bank: Bank) -> tuple[dict, str]:
    """``casadi.external`` of each estimator's full-measurement step; returns ``(functions, note)``.

    The bank's library holds its own emitted steps (static, not CasADi's calling convention), so
    ``casadi.external`` finds no ``<m>_<e>_step_m<mask>`` there; the generated ``<m>_casadi.c``
    (CasADi's code of the same steps) is then compiled alone with ``-Dcasadi_int=long long``
    (casadi reads 64-bit sparsity patterns) for this peer; nothing is generated.
    """
    import casadi

    m = bank.manifest
    names = {e["name"]: f"{bank.model}_{e['name'].lower()}_step_m{2 ** len(e['measurements']) - 1}"
             for e in m["bank"]}
    try:
        return {e: casadi.external(s, str(bank.library_path)) for e, s in names.items()}, \
            f"casadi.external on the bank library {bank.library_path.name}"
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1]
    src = generated_dir() / bank.model / f"{bank.model}_casadi.c"
    if not src.is_file():
        raise FileNotFoundError(f"casadi.external failed on the bank library ({first}) and "
                                f"{src} is not there to rebuild")
    lib = build_library(f"{bank.model}_casadi_ext", src.parent, [src.name],
                        extra_flags=("-Dcasadi_int=long long",))
    return {e: casadi.external(s, str(lib)) for e, s in names.items()}, \
        (f"not in the bank library ({first}): CasADi's own {src.name} built with "
         f"-Dcasadi_int='long long' ({lib.name})")


def casadi_run(fn, bank: Bank, e: int, u, y):
    """Call one generated step per sample through casadi; returns the lists of DM z and P.

    As a casadi user would: constants as DM once, the state carried as the DM outputs, the
    measurements converted to DM once and sliced per step (a numpy-to-DM conversion per step
    would add about 14 us).
    """
    import casadi

    cfg = bank.config
    DM = casadi.DM
    p, q, r = DM(bank.p), DM(cfg.q[e]), DM(cfg.r[e])
    lo, hi = DM(cfg.lo), DM(cfg.hi)
    z, P, w = DM(cfg.z0[e]), DM(cfg.p0[e]), DM(np.zeros(max(bank.dims["n_w"], 1)))
    n = len(u)
    Y = DM(np.ascontiguousarray(y.T))          # converted once; one column per step
    zs, Ps = [z], [P]
    for k in range(1, n):
        out = fn(z, P, w, float(u[k - 1, 0]), Y[:, k], p, q, r, lo, hi)
        z, P, w = out[0], out[1], out[2]
        zs.append(z)
        Ps.append(P)
    return zs, Ps


def casadi_histories(result) -> tuple[np.ndarray, np.ndarray]:
    """The DM histories of :func:`casadi_run` as arrays (outside the timed loop)."""
    zs, Ps = result
    return (np.array([np.asarray(v.full()).ravel() for v in zs]),
            np.array([np.asarray(v.full()) for v in Ps]))


# -- timing -------------------------------------------------------------------------------------

def _timed(fn) -> tuple[int, object]:
    gc_was = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter_ns()
        out = fn()
        t1 = time.perf_counter_ns()
    finally:
        if gc_was:
            gc.enable()
    return t1 - t0, out


def time_c_loops(bank: Bank, floor, u, y, repeats: int) -> dict[str, Method]:
    """The compiled loops over all N samples, repeats interleaved so drift hits all alike."""
    n = len(u)
    big = n + 1                               # store only sample 0: no histories
    methods = {
        "bank": Method("bank", "generated bank, C loop", "bank", n),
        "bank_e1": Method("bank_e1", "generated bank, C loop", "E1", n),
        "floor": Method("floor", "hand-written C floor, C loop", "bank", n),
        "floor_e1": Method("floor_e1", "hand-written C floor, C loop", "E1", n),
    }
    runs = {
        "bank": lambda: bank.run(u, y, decimate=big, keep_P=False),
        "bank_e1": lambda: bank.run(u, y, decimate=big, keep_P=False, estimators=["E1"]),
    }
    if floor is not None:
        runs["floor"] = lambda: floor.run(u, y, decimate=0, active=floor.active())
        runs["floor_e1"] = lambda: floor.run(u, y, decimate=0, active=floor.active(["E1"]))
    keys = list(runs)
    for key in keys:                          # warm-up: caches, page faults, branch predictors
        runs[key]()
    for rep in range(repeats):
        order = keys[rep % len(keys):] + keys[:rep % len(keys)]
        for key in order:
            ns, _ = _timed(runs[key])
            methods[key].ns.append(ns / n)
    return methods


def time_bank_floor_pairs(bank: Bank, floor, u, y, pairs: int) -> list[float]:
    """``ratio_bank_to_floor``: the bank's C loop over the time of the floor's, in ``pairs``
    adjacent pairs of short runs over the same samples (the order alternating), one ratio a pair.

    This VM's speed swings by up to 2x between runs a tenth of a second apart (the C-loop rows:
    the bank 740-1,130 and the floor 505-863 ns per sample in one bench), so a ratio of the
    rows' medians moved from 1.28 to 1.47 between two benches an hour apart; two runs of a few
    milliseconds side by side see the same machine, and the median of 21 to 101 such ratios
    (of 100,000 to 10,000 samples) was 1.28-1.32 in seven runs, idle or with the suite running
    beside them (callgrind's instruction ratio of the two loops is 1.18: docs/performance.md)."""
    n = len(u)
    big = n + 1
    runs = (lambda: bank.run(u, y, decimate=big, keep_P=False),      # as in the C-loop row
            lambda: floor.run(u, y, decimate=0, active=floor.active()))
    for fn in runs:
        fn()
    ratios = []
    for i in range(pairs):
        order = (0, 1) if i % 2 else (1, 0)
        t = {}
        for k in order:
            t[k], _ = _timed(runs[k])
        ratios.append(t[0] / t[1])
    return ratios


def _check_bank_run(run, what: str) -> None:
    if np.any(run.status != 0):
        raise RuntimeError(f"the generated bank diverged on the benchmark data ({what}: status "
                           f"{run.status.tolist()}); the benchmark needs a healthy run")


def time_ctypes_call(bank: Bank, u, y, repeats: int) -> Method:
    """One ctypes call of ``<m>_bank_run`` per sample, state carried: the per-call overhead."""
    meth = Method("ctypes_call", "ctypes call of bank_run per sample", "bank", len(u))
    sig = bank.manifest["functions"]["bank_run"]
    fn = bind(bank.cdll, sig)
    cfg = bank.config
    keep = [np.ascontiguousarray(bank.p, dtype=float), np.ascontiguousarray(cfg.q),
            np.ascontiguousarray(cfg.r), cfg.lo, cfg.hi]
    fixed = {"n": 1, "p": c_ptr(keep[0]), "q": c_ptr(keep[1]), "r": c_ptr(keep[2]),
             "lo": c_ptr(keep[3]), "hi": c_ptr(keep[4]), "active": (1 << len(bank.names)) - 1,
             "decim": 0, "z_hist": None, "P_hist": None, "nu_hist": None, "nis_hist": None}
    names = [a for a, _ in sig["args"]]
    unknown = [a for a in names if a not in fixed and a not in ("u", "y", "state")]
    if unknown:
        meth.reason = f"bank_run has arguments this benchmark does not know: {unknown}"
        return meth
    iu, iy, ist = names.index("u"), names.index("y"), names.index("state")
    du, dy = u.strides[0], y.strides[0]
    u0, y0 = c_ptr(u), c_ptr(y)
    z_off = bank.layout["z"]
    final = None
    for _ in range(repeats):
        st = bank.initial_state()
        args = [fixed.get(a) for a in names]
        args[ist] = c_ptr(st)

        def loop():
            for k in range(len(u)):
                args[iu] = u0 + k * du
                args[iy] = y0 + k * dy
                fn(*args)
        ns, _ = _timed(loop)
        meth.ns.append(ns / len(u))
        final = st[:, z_off:z_off + bank.dims["n_x"]].copy()
    meth.final_z = final
    return meth


def time_bank_api_call(bank: Bank, u, y, repeats: int) -> tuple[Method, np.ndarray]:
    """``Bank.run`` on one sample at a time (the Python API per sample)."""
    meth = Method("bank_api_call", "Bank.run per sample (Python API)", "bank", len(u))
    z = None
    for _ in range(repeats):
        st = bank.initial_state()
        zs = np.empty((len(u), len(bank.names), bank.dims["n_x"]))

        def loop():
            for k in range(len(u)):
                zs[k] = bank.run(u[k:k + 1], y[k:k + 1], state=st, decimate=1, keep_P=False).z[0]
        ns, _ = _timed(loop)
        meth.ns.append(ns / len(u))
        z = zs
    return meth, z


def time_per_estimator(key: str, label: str, runner, bank: Bank, u, y, repeats: int,
                       ref_z, ref_P, finish=None) -> tuple[Method, Method]:
    """A per-step peer run estimator by estimator; returns its bank and E1 records.

    ``runner(e, rows)`` is timed; ``finish(result) -> (z, P)`` (untimed) makes arrays of it.
    """
    rows_of = {e["name"]: e["measurement_indices"] for e in bank.manifest["bank"]}
    whole = Method(key, label, "bank", len(u))
    e1 = Method(f"{key}_e1", label, "E1", len(u))
    per_e: dict[str, list[float]] = {name: [] for name in bank.names}
    results = {}
    for _ in range(repeats):
        for e, name in enumerate(bank.names):
            ns, res = _timed(lambda: runner(e, rows_of[name]))
            per_e[name].append(ns / len(u))
            results[name] = res
    whole.ns = [sum(per_e[name][r] for name in bank.names) for r in range(repeats)]
    e1.ns = list(per_e[bank.names[0]])
    arrays = {name: (finish or (lambda res: res))(res) for name, res in results.items()}
    errs = [agreement(arrays[name][0], ref_z[:, e], arrays[name][1], ref_P[:, e], len(u))
            for e, name in enumerate(bank.names)]
    whole.agree = {"z": max(a["z"] for a in errs), "P": max(a["P"] for a in errs),
                   "over_samples": len(u), "ok": all(a["ok"] for a in errs)}
    e1.agree = errs[0]
    return whole, e1


# -- pipeline ------------------------------------------------------------------------------------

def _scenario_toml(duration_s: float) -> str:
    return (f'name = "bench-fault-free"\ndescription = "ehafdd bench: fault-free study"\n'
            f'duration_s = {duration_s!r}\nseed = {SEED}\nmodel = "{MODEL}"\n[command]\n'
            f"offset_deg = {COMMAND[0]!r}\namplitude_deg = {COMMAND[1]!r}\n"
            f"omega_rad_s = {COMMAND[2]!r}\n")


def _subprocess_env(**extra: str) -> dict[str, str]:
    """Our environment with this runtime's parent folder first on PYTHONPATH (``-m runtime``)."""
    root = str(Path(__file__).resolve().parent.parent)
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
    """The study in process (:func:`runtime.studies.study.simulate` and its result: truth, bank,
    evaluation), in rounds interleaved with its two compiled stages timed over as many samples
    as the study has (its own fault-free data): the truth alone, the bank's C loop alone (as in
    its C-loop row) and both at once on two threads (both calls release the GIL).  Each round's efficiency is max(truth,
    bank) per sample over the study's per sample, so a change of the machine's speed between
    rounds (this VM's swings by 2x within minutes) hits both sides of a ratio alike.
    ``together / max(alone)`` is what running two loops at once costs on this machine: the best
    efficiency a two-thread pipeline reaches here is its inverse."""
    import threading

    from .io.scenario import parse_scenario
    from .studies.study import result_dict, simulate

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


# -- the report ---------------------------------------------------------------------------------

def _machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import casadi
        casadi_version = casadi.__version__
    except ImportError:
        casadi_version = None
    cc = find_compiler()
    return {"cpu": cpu, "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "casadi": casadi_version, "cc": compiler_version(cc).splitlines()[0],
            "cflags": " ".join(CFLAGS)}


def _met(key: str, value) -> bool | None:
    if value is None:
        return None
    op, goal, _, _ = TARGETS[key]
    return value <= goal if op == "<=" else value >= goal


def run_bench(quick: bool = False, campaign: bool = False, fleet: bool = False) -> dict:
    """Run every measurement; return the JSON-ready result (see the module docstring)."""
    cfg = QUICK if quick else FULL
    n, n_py = cfg["n"], cfg["n_py"]
    _progress("loading the bank and the truth (compiling if needed)")
    bank = Bank(MODEL)
    truth = Truth(bank.manifest["truth"])
    u, y = bench_data(n, bank, truth)
    notes: list[str] = []
    methods: dict[str, Method] = {}

    # reference runs of the generated bank: all N (decimated) and the per-step slice
    d_agree = max(1, n // 10_000)
    ref = bank.run(u, y, decimate=d_agree, keep_P=True)
    _check_bank_run(ref, f"{n} samples")
    ref_py = bank.run(u[:n_py], y[:n_py], decimate=1, keep_P=True)

    floor = None
    try:
        floor = floor_bank(bank)
    except (FileNotFoundError, ValueError, BuildError) as exc:
        notes.append(f"floor unavailable: {exc}")

    _progress(f"timing the C loops over {n} samples, {cfg['repeats']} repeats")
    methods.update(time_c_loops(bank, floor, u, y, cfg["repeats"]))
    if floor is not None:
        z, P, _, _ = floor.run(u, y, decimate=d_agree, keep_P=True)
        methods["floor"].agree = agreement(z, ref.z, P, ref.P, n)
        z1, P1, _, _ = floor.run(u, y, decimate=d_agree, keep_P=True, active=floor.active(["E1"]))
        methods["floor_e1"].agree = agreement(z1[:, 0], ref.z[:, 0], P1[:, 0], ref.P[:, 0], n)
        methods["floor"].note = methods["floor_e1"].note = "benchmarks/floor_eha.c"
    else:
        for key in ("floor", "floor_e1"):
            methods[key].reason = notes[-1]
    pairs = (time_bank_floor_pairs(bank, floor, u[:cfg["pair_n"]], y[:cfg["pair_n"]],
                                   cfg["pairs"]) if floor is not None else [])
    e1 = bank.run(u, y, decimate=d_agree, keep_P=True, estimators=["E1"])
    methods["bank_e1"].agree = agreement(e1.z[:, 0], ref.z[:, 0], e1.P[:, 0], ref.P[:, 0], n)

    _progress(f"timing the per-step peers over {n_py} samples, {cfg['py_repeats']} repeats")
    up, yp = u[:n_py], y[:n_py]
    m = time_ctypes_call(bank, up, yp, cfg["py_repeats"])
    if m.available:
        m.agree = agreement(m.final_z, ref_py.z[-1], over=n_py)
    methods[m.key] = m
    m, z_api = time_bank_api_call(bank, up, yp, cfg["py_repeats"])
    m.agree = agreement(z_api, ref_py.z, over=n_py)
    methods[m.key] = m

    try:
        fns, how = casadi_steps(bank)
        whole, one = time_per_estimator(
            "casadi", "casadi.Function (external) per step",
            lambda e, rows: casadi_run(fns[bank.names[e]], bank, e, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P, finish=casadi_histories)
        whole.note = one.note = how
    except (ImportError, RuntimeError, FileNotFoundError) as exc:
        whole = Method("casadi", "casadi.Function (external) per step", "bank", reason=str(exc))
        one = Method("casadi_e1", "casadi.Function (external) per step", "E1", reason=str(exc))
    methods[whole.key], methods[one.key] = whole, one

    try:
        peers = load_peers()
        model = peers.EhaModel.from_manifest(bank.manifest)
        why_not = None
    except (FileNotFoundError, KeyError) as exc:
        why_not = f"numpy and filterpy peers unavailable: {exc}"
        notes.append(why_not)
    if why_not is None:
        whole, one = time_per_estimator(
            "numpy", "numpy EKF per step",
            lambda e, rows: peers.numpy_ekf(model, bank.config, e, rows, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P)
    else:
        whole = Method("numpy", "numpy EKF per step", "bank", reason=why_not)
        one = Method("numpy_e1", "numpy EKF per step", "E1", reason=why_not)
    methods[whole.key], methods[one.key] = whole, one
    try:
        import filterpy  # noqa: F401
        if why_not is not None:
            raise ImportError(why_not)
        whole, one = time_per_estimator(
            "filterpy", "filterpy ExtendedKalmanFilter",
            lambda e, rows: peers.filterpy_ekf(model, bank.config, e, rows, up, yp),
            bank, up, yp, cfg["py_repeats"], ref_py.z, ref_py.P)
    except ImportError as exc:
        why = why_not or f"filterpy is not installed (pip install filterpy, or the test extra): {exc}"
        whole = Method("filterpy", "filterpy ExtendedKalmanFilter", "bank", reason=why)
        one = Method("filterpy_e1", "filterpy ExtendedKalmanFilter", "E1", reason=why)
    methods[whole.key], methods[one.key] = whole, one

    _progress(f"timing the pipeline: truth, {cfg['study_s']:g} s study in process")
    truth_ns = time_truth(truth, n, cfg["repeats"])
    pipeline = time_pipeline(bank, truth, cfg["study_s"], cfg["study_repeats"])

    with tempfile.TemporaryDirectory(prefix="ehafdd-bench-") as tmp_s:
        tmp = Path(tmp_s)
        _progress(f"ehafdd study end to end ({cfg['study_s']:g} s, warm cache)")
        cli = time_study_cli(cfg["study_s"], cfg["cli_repeats"], tmp)
        _progress(f"peak memory of a {cfg['memory_study_s']:g} s study")
        memory = study_peak_rss(cfg["memory_study_s"], tmp)
        _progress("regenerate and compile from scratch")
        regen = regenerate_compile(tmp)

    res = _assemble(cfg, quick, bank, methods, pipeline, truth_ns, cli, memory, regen, notes,
                    pairs)
    from .export.bench import add_export_cost     # issue #16: the exported C step's cost
    _progress("the exported FDD step against the bank alone")
    res = add_export_cost(res, MODEL, quick)
    if fleet:
        from .bench_campaign import add_fleet_row
        _progress("the fleet campaign: 20 calibrations, then its runs (minutes)")
        res = add_fleet_row(res, quick)
    if campaign:
        from .bench_campaign import add_campaign_row
        _progress("the campaign: one worker, the local pool, a local Dask cluster (minutes)")
        res = add_campaign_row(res, quick)
    return res


def _assemble(cfg, quick, bank, methods, pipeline, truth_ns, cli, memory, regen, notes,
              pairs) -> dict:
    T = bank.T
    bank_ns = methods["bank"].median
    same = {"bank": methods["bank"].median, "E1": methods["bank_e1"].median}
    out_methods = {}
    order = ["floor", "bank", "floor_e1", "bank_e1"]
    for key in order + [k for k in methods if k not in order]:
        m = methods[key]
        ref = same[m.work]
        out_methods[key] = {
            "label": m.label, "work": m.work, "available": m.available, "reason": m.reason,
            "note": m.note, "steps_timed": m.steps, "ns_per_sample": summary(m.ns),
            "ratio_to_bank": (m.median / ref) if m.available and ref else None,
            "x_realtime": (T * 1e9 / m.median) if m.available else None,
            "agreement": m.agree}
    floor_ns = methods["floor"].median
    pipeline_ns = pipeline["wall_s"]["median"] * 1e9 / pipeline["samples"]
    fp, fp1 = methods["filterpy"].median, methods["filterpy_e1"].median
    full_study = cfg["study_s"] == FULL["study_s"]
    res = {
        "format": "ehafdd-bench/1",
        "quick": quick,
        "model": bank.model,
        "T_s": T,
        "machine": _machine(),
        "n_samples": cfg["n"], "repeats": cfg["repeats"],
        "n_python_steps": cfg["n_py"], "python_repeats": cfg["py_repeats"],
        "tolerance": TOL,
        "methods": out_methods,
        "bank_ns_per_sample": bank_ns,
        "bank_e1_ns_per_step": methods["bank_e1"].median,
        "floor_ns_per_sample": floor_ns,
        "floor_e1_ns_per_step": methods["floor_e1"].median,
        # the median of the ratios of adjacent short runs (time_bank_floor_pairs)
        "ratio_bank_to_floor": statistics.median(pairs) if pairs else None,
        "ratio_bank_to_floor_pairs": summary(pairs),
        "ratio_bank_to_floor_pair_samples": cfg["pair_n"],
        # the same from the C-loop rows: their medians, and within each round of the rows
        "ratio_bank_to_floor_rows": bank_ns / floor_ns if floor_ns else None,
        "ratio_bank_to_floor_per_repeat": summary(
            [b / f for b, f in zip(methods["bank"].ns, methods["floor"].ns)]),
        "ratio_bank_e1_to_floor_e1": (methods["bank_e1"].median / methods["floor_e1"].median
                                      if methods["floor_e1"].available else None),
        "ratio_filterpy_to_bank": fp / bank_ns if fp else None,
        "ratio_filterpy_e1_step_to_bank": fp1 / bank_ns if fp1 else None,
        "ratio_numpy_to_bank": (methods["numpy"].median / bank_ns),
        "ratio_ctypes_call_to_bank": (methods["ctypes_call"].median / bank_ns
                                      if methods["ctypes_call"].available else None),
        "bank_x_realtime": T * 1e9 / bank_ns,
        "truth_ns_per_sample": summary(truth_ns),
        "pipeline": pipeline,
        "pipeline_x_realtime": pipeline["x_realtime"],
        # the pipeline's limit is its slowest compiled stage (truth and bank on two cores)
        "pipeline_ns_per_sample": pipeline_ns,
        # measured in the pipeline's own rounds (module docstring); the same against the C-loop
        # row and the truth row, timed minutes apart, beside it
        "pipeline_efficiency": pipeline["efficiency_per_round"]["median"],
        "pipeline_efficiency_in_study": pipeline["efficiency_in_study"]["median"],
        "pipeline_efficiency_against_rows": (max(bank_ns, statistics.median(truth_ns))
                                             / pipeline_ns if pipeline_ns else None),
        # what two compiled loops at once cost here: the machine's limit of the efficiency above
        "pipeline_stages_together_slowdown": pipeline["stages_together"]["slowdown"],
        "pipeline_efficiency_limit_here": 1.0 / pipeline["stages_together"]["slowdown"],
        "pipeline_to_stages_together": (pipeline["stages_together"]["together_ns"]["median"]
                                        / pipeline_ns if pipeline_ns else None),
        "study_cli": cli,
        "study_cli_s": cli["no_recording_s"]["median"],
        "study_cli_recording_s": cli["recording_s"]["median"],
        "memory": memory,
        "study_100s_peak_rss_mb": memory["peak_rss_mb"] if memory["duration_s"] == 100.0 else None,
        "regenerate": regen,
        "regenerate_s": regen["generate_s"],
        "compile_s": regen["compile_s"],
        "regenerate_compile_s": regen["total_s"],
        "notes": notes,
    }
    targets = []
    for key, (op, goal, unit, text) in TARGETS.items():
        value = res.get(key)
        skipped = key in ("study_cli_s", "study_cli_recording_s",
                          "study_100s_peak_rss_mb") and not full_study
        met = None if skipped else _met(key, value)
        targets.append({"name": key, "description": text, "goal": f"{op} {goal:g} {unit}",
                        "measured": value, "unit": unit, "met": met,
                        "note": "not checked: --quick runs a shorter study" if skipped else None})
    res["targets"] = targets
    disagree = [k for k, m in out_methods.items() if m["agreement"] and not m["agreement"]["ok"]]
    res["all_agree"] = not disagree
    res["disagree"] = disagree
    return res


def _together_line(res: dict) -> str:
    st = res["pipeline"]["stages_together"]
    return (f"truth and bank C loops alone {_fmt_ns(st['truth_ns']['median'])} and "
            f"{_fmt_ns(st['bank_ns']['median'])} ns per sample, both at once on two threads "
            f"{_fmt_ns(st['together_ns']['median'])} ns = {st['slowdown']:.2f}x the slower alone "
            f"(rounds {st['slowdown_per_round']['min']:.2f}-{st['slowdown_per_round']['max']:.2f}x): "
            f"the best pipeline_efficiency two threads reach on this machine now is "
            f"{res['pipeline_efficiency_limit_here']:.2f}; the pipeline is at "
            f"{res['pipeline_to_stages_together']:.2f} of its two stages run at once")


def _fmt_ns(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:,.1f}" if v < 1e5 else f"{v:,.0f}"


def _fleet_lines(row) -> list[str]:
    from .bench_campaign import format_fleet
    return format_fleet(row)


def _campaign_lines(row) -> list[str]:
    if not row:
        return []
    from .bench_campaign import format_campaign
    return format_campaign(row)


def format_report(res: dict) -> str:
    """The printed tables: methods, derived multiples, targets."""
    mach = res["machine"]
    lines = [f"ehafdd bench: model {res['model']}, T = {res['T_s'] * 1e6:g} us; C loops over "
             f"{res['n_samples']:,} samples x {res['repeats']} repeats; per-step peers over "
             f"{res['n_python_steps']:,} samples x {res['python_repeats']}"
             + (" (--quick)" if res["quick"] else ""),
             f"machine: {mach['cpu']}, {mach['cpus']} CPUs; {mach['cc']}; CFLAGS {mach['cflags']}",
             "",
             f"{'method':<40} {'work':<8} {'ns/sample':>11} {'spread min-max':>21} "
             f"{'x bank':>9} {'x real':>8}  agrees (max rel. diff z, P)"]
    for m in res["methods"].values():
        work = "E1+E2+E3" if m["work"] == "bank" else "E1"
        if not m["available"]:
            lines.append(f"{m['label']:<40} {work:<8} {'n/a':>11}  {m['reason']}")
            continue
        s = m["ns_per_sample"]
        a = m["agreement"]
        agree = "-" if a is None else (
            f"{'yes' if a['ok'] else 'NO '} {a['z']:.1e}" + ("" if a["P"] is None
                                                            else f", {a['P']:.1e}")
            + f" ({a['over_samples']:,} samples)")
        lines.append(f"{m['label']:<40} {work:<8} {_fmt_ns(s['median']):>11} "
                     f"{_fmt_ns(s['min']) + ' - ' + _fmt_ns(s['max']):>21} "
                     f"{m['ratio_to_bank']:>8.2f}x {m['x_realtime']:>7.2f}x  {agree}")
    lines.append("('x bank': time relative to the generated bank doing the same work; "
                 "'x real': multiple of real time, T / time)")
    seen = []
    for m in res["methods"].values():
        if m["available"] and m["note"] and m["note"] not in seen:
            seen.append(m["note"])
            lines.append(f"{m['label']}: {m['note']}")
    p = res["pipeline"]
    cli = res["study_cli"]
    regen = res["regenerate"]
    mem = res["memory"]
    lines += ["",
              f"bank: {_fmt_ns(res['bank_ns_per_sample'])} ns per sample = "
              f"{res['bank_x_realtime']:.1f}x real time; truth simulation "
              f"{_fmt_ns(res['truth_ns_per_sample']['median'])} ns per sample",
              f"pipeline (truth + bank + evaluation, {p['duration_s']:g} s study in process, "
              f"{p['samples']:,} samples): {p['wall_s']['median']:.3f} s = "
              f"{p['x_realtime']:.1f}x real time (diagnosis {p['diagnosis']}); "
              f"{_fmt_ns(res['pipeline_ns_per_sample'])} ns per sample; "
              f"{res['pipeline_efficiency']:.2f} of max(truth, bank) timed in the same rounds "
              f"(median; rounds {p['efficiency_per_round']['min']:.2f}-"
              f"{p['efficiency_per_round']['max']:.2f}; against the bank's C-loop row and the "
              f"truth row: {res['pipeline_efficiency_against_rows']:.2f}; against the study's "
              f"own slower stage, its thread's CPU in the same run: "
              f"{res['pipeline_efficiency_in_study']:.2f}); process CPU "
              f"{p['cpu_s']['median']:.3f} s (load average {p['load_average'][0]:.1f} on "
              f"{res['machine']['cpus']} CPUs)",
              _together_line(res),
              f"ehafdd study {cli['duration_s']:g} s end to end, warm cache: "
              f"{cli['no_recording_s']['median']:.3f} s without recording, "
              f"{cli['recording_s']['median']:.3f} s with it",
              f"peak RSS of a {mem['duration_s']:g} s study: "
              + ("n/a" if mem["peak_rss_mb"] is None else f"{mem['peak_rss_mb']:.0f} MiB"),
              f"regenerate + compile from scratch: {regen['total_s']:.2f} s (generate "
              f"{regen['generate_s']:.2f} s, compile {regen['compile_s']:.2f} s; regenerated "
              f"files {'match' if regen['matches_committed'] else 'DIFFER FROM'} generated/)",
              *_campaign_lines(res.get("campaign")),
              *_fleet_lines(res.get("fleet")),
              "",
              f"{'target':<58} {'goal':>10} {'measured':>12}  met"]
    for t in res["targets"]:
        v = t["measured"]
        shown = "-" if v is None else (f"{v:.2f} {t['unit']}" if t["unit"] != "MiB"
                                       else f"{v:.0f} {t['unit']}")
        met = {True: "yes", False: "no", None: "-"}[t["met"]]
        lines.append(f"{t['description']:<58} {t['goal']:>10} {shown:>12}  {met}"
                     + (f"  ({t['note']})" if t["note"] else ""))
    lines.append("(same work: filterpy runs E1, E2 and E3 per sample like the bank; the second "
                 "filterpy line compares one filterpy E1 step with a whole bank sample)")
    pairs, paired = res["ratio_bank_to_floor_pairs"], res["ratio_bank_to_floor_per_repeat"]
    if pairs:
        lines.append(f"(bank / floor: the median of {pairs['n']} adjacent pairs of "
                     f"{res['ratio_bank_to_floor_pair_samples']:,}-sample runs, quartiles "
                     f"{pairs['q1']:.2f}-{pairs['q3']:.2f}x; from the C-loop rows' medians "
                     f"{res['ratio_bank_to_floor_rows']:.2f}x, within their rounds median "
                     f"{paired['median']:.2f}x, {paired['min']:.2f}-{paired['max']:.2f}x)")
    for note in res["notes"]:
        lines.append(f"note: {note}")
    lines.append("all methods agree with the generated bank" if res["all_agree"] else
                 f"DISAGREEMENT with the generated bank: {', '.join(res['disagree'])}")
    return "\n".join(lines)
