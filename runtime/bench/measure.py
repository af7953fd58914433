"""What every row of ``ehafdd bench`` is measured with: the benchmark's settings (``FULL``,
``QUICK``), its data set (:func:`bench_data`: a noisy fault-free closed-loop truth run), the
timer, the :class:`Method` record of a timed method with its summary statistics, and the
agreement of a method's estimates with the generated bank's (:func:`agreement`)."""

from __future__ import annotations

import gc
import statistics
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..engine.bank import Bank
from ..engine.truth import Truth
from ..io.scenario import PAPER_COMMAND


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
