"""The cost of the exported FDD step against the bank alone, for ``ehafdd bench``.

The package is exported to a temporary folder (without conformance data or measurements), its
replay tool is built at -O2 with the strict flags, and ``--bench`` times, in one process on the
same recording, (a) ``<m>_fdd_step`` per sample (bank + flags + isolation + monitors) and (b)
the generated ``<m>_bank_run`` over all samples in one call with the same tuning and no
histories (what ``ehafdd bench`` calls "bank"); best of the repeats, CPU time.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

TARGET_RATIO = 1.1          # the goal: the diagnosis around the bank costs at most a tenth of it
DURATION_S = {False: 0.5, True: 0.1}     # recording length, full / --quick
REPEATS = {False: 15, True: 3}


def export_cost(model: str = "eha", quick: bool = False) -> dict:
    """``{"ratio_export_to_bank", "fdd_ns_per_sample", "bank_ns_per_sample", ...}``."""
    from ..engine.bank import Bank
    from ..export.conformance import simulate_recording
    from ..export.measure import bench
    from ..export.package import export_package
    with tempfile.TemporaryDirectory(prefix="ehafdd-export-bench-") as tmp:
        pkg = Path(tmp) / "pkg"
        export_package(pkg, model, conformance=False, measure=False)
        bank = Bank(model)
        rec = simulate_recording({"name": "bench", "duration_s": DURATION_S[quick], "seed": 3},
                                 bank, Path(tmp) / "bench.csv")
        res = bench(pkg, bank.model, "float" if bank.precision == "float32" else "double", rec,
                    repeats=REPEATS[quick])
    return {"ratio_export_to_bank": res["ratio_fdd_to_bank"],
            "fdd_ns_per_sample": res["fdd_ns_per_sample"],
            "bank_ns_per_sample": res["bank_ns_per_sample"],
            "ratio_mean_per_repeat": res["ratio_mean_per_repeat"], "samples": res["samples"],
            "repeats": res["repeats"], "model": model}


def add_export_cost(res: dict, model: str = "eha", quick: bool = False) -> dict:
    """Add ``ratio_export_to_bank`` (and its target row) to an ``ehafdd bench`` result."""
    try:
        cost = export_cost(model, quick)
    except (RuntimeError, OSError, ValueError) as exc:   # BuildError, no compiler, bad output:
        # the bench keeps its other numbers and says why this one is absent
        res["ratio_export_to_bank"] = None
        res.setdefault("notes", []).append(f"exported FDD step not timed: {exc}")
        cost = None
    else:
        res["ratio_export_to_bank"] = cost["ratio_export_to_bank"]
    res["export_cost"] = cost
    value = res["ratio_export_to_bank"]
    res.setdefault("targets", []).append({
        "name": "ratio_export_to_bank",
        "description": "exported C step (bank+flags+isolation) / bank alone",
        "goal": f"<= {TARGET_RATIO:g} x", "measured": value, "unit": "x",
        "met": None if value is None else value <= TARGET_RATIO,
        "note": None if cost is None else (f"{cost['fdd_ns_per_sample']:.0f} vs "
                                           f"{cost['bank_ns_per_sample']:.0f} ns per sample")})
    return res
