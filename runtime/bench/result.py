"""The JSON result of ``ehafdd bench`` (``format: ehafdd-bench/1``): every method's row, the
derived ratios and multiples of real time, the machine, and the targets with whether each is
met (:data:`TARGETS`)."""

from __future__ import annotations

import os
import platform
import statistics
from pathlib import Path

import numpy as np

from ..contract.build import CFLAGS, compiler_version, find_compiler
from .measure import FULL, TOL, summary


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
