"""Recordings for the calibration rows of ``ehafdd bench`` (the runtime's truth, a plant with
changed constants) and their formatting; the timing itself is modelgen's
(:mod:`modelgen.analysis.calibration_bench`), called by runtime/cli.py."""

from __future__ import annotations

import numpy as np

from .engine.truth import Truth

PLANT_REL = {"A": -0.015, "Vo": 0.05, "m": -0.04, "beq": 0.2, "C1g": -0.05, "C2g": -0.25}
COMMAND = (0.4, 1.0, 15.0)


def bench_recordings(quick: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(t, inputs (n, 1), measurements (n, 2)) for 0.5 s and (unless quick) 5 s."""
    truth = Truth("eha_truth")
    names = truth.constant_names
    out = []
    for duration in ((0.5,) if quick else (0.5, 5.0)):
        p = truth.p.copy()
        for k, r in PLANT_REL.items():
            p[names.index(k)] *= 1 + r
        n = int(round(duration / truth.T)) + 1
        rec, _ = truth.run(truth.start(np.random.SeedSequence(3), p=p), n, COMMAND,
                           keep_truth=False)
        cols = truth.columns
        out.append((np.arange(n) * truth.T, rec[:, [cols.index("i_c")]],
                    rec[:, [cols.index("x"), cols.index("pm")]]))
    return out


def format_rows(rows: list[dict]) -> str:
    lines = ["", "calibration (eha, plant A -1.5 %, Vo +5 %, m -4 %, beq +20 %, C1g -5 %, "
             "C2g -25 %; 100 kHz):"]
    for r in rows:
        tgt = "" if r["target_s"] is None else \
            f" (target {r['target_s']:.0f} s: {'met' if r['meets_target'] else 'MISSED'})"
        lines.append(f"  {r['recording_s']:.1f} s recording: {r['wall_s']:.1f} s, "
                     f"{r['iterations']} iterations{tgt}")
    return "\n".join(lines)
