"""Recordings for the calibration rows of ``ehafdd bench`` (the runtime's truth, a plant that
is not the model) and their formatting; the timing itself is modelgen's
(:mod:`modelgen.analysis.calibration_bench`), called by runtime/cli.py.

Two plants: the constants of issue #13's plant alone (A -1.5 %, Vo +5 %, m -4 %, beq +20 %,
C1g -5 %, C2g -25 %; the rows of the default model) and the whole plant, with its second-order
valve (100 Hz, damping 0.7) and 600 N of Coulomb friction (the rows of a model that calibrates
the valve's two constants, docs/calibration.md).
"""

from __future__ import annotations

import numpy as np

from ..engine.truth import Truth
from ..io.plant import parse_plant, plant_vector

PLANT_REL = {"A": -0.015, "Vo": 0.05, "m": -0.04, "beq": 0.2, "C1g": -0.05, "C2g": -0.25}
UNMODELLED = {"valve_hz": 100.0, "valve_damping": 0.7, "coulomb_N": 600.0}
COMMAND = (0.4, 1.0, 15.0)


def plant_text(whole: bool) -> str:
    """The benchmark plant's differences from the model, as text (``whole``: with the valve and
    friction)."""
    text = "A -1.5 %, Vo +5 %, m -4 %, beq +20 %, C1g -5 %, C2g -25 %"
    return text + (", valve 100 Hz / 0.7, Coulomb 600 N" if whole else "")


def bench_recordings(quick: bool = False, whole_plant: bool = False
                     ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(t, inputs (n, 1), measurements (n, 2)) for 0.5 s and (unless quick) 5 s; with
    ``whole_plant`` the plant also has the unmodelled second-order valve and Coulomb friction."""
    truth = Truth("eha_truth")
    table = {k: {"rel": r} for k, r in PLANT_REL.items()}
    if whole_plant:
        table.update(UNMODELLED)
    p = plant_vector(parse_plant("bench plant", table), truth.manifest)
    out = []
    for duration in ((0.5,) if quick else (0.5, 5.0)):
        n = int(round(duration / truth.T)) + 1
        rec, _ = truth.run(truth.start(np.random.SeedSequence(3), p=p), n, COMMAND,
                           keep_truth=False)
        cols = truth.columns
        out.append((np.arange(n) * truth.T, rec[:, [cols.index("i_c")]],
                    rec[:, [cols.index("x"), cols.index("pm")]]))
    return out


def format_rows(rows: list[dict]) -> str:
    """The calibration benchmark's rows as console lines (a header line per model and plant)."""
    lines = []
    for r in rows:
        if r.get("header"):
            lines += ["", f"calibration ({r['model']}, plant {r['plant']}; 100 kHz):"]
        tgt = "" if r["target_s"] is None else \
            f" (target {r['target_s']:.0f} s: {'met' if r['meets_target'] else 'MISSED'})"
        lines.append(f"  {r['recording_s']:.1f} s recording: {r['wall_s']:.1f} s, "
                     f"{r['iterations']} iterations{tgt}")
    return "\n".join(lines)
