"""``ehafdd bench`` rows for calibration: the wall time of one calibration of a recording.

Issue #13's targets on this 2-core machine: a 0.5 s recording in at most 10 s, a 5 s one in at
most 60 s.  The recording arrays come from the CLI (the runtime's truth); this only times.
"""

from __future__ import annotations

import time

from .calibration import Data, calibrate

TARGET_S = {0.5: 10.0, 5.0: 60.0}


def time_calibration(spec, t, u, y, name: str = "bench") -> dict:
    """Calibrate ``spec`` on one recording; the row (duration, wall time, target, iterations)."""
    t0 = time.perf_counter()
    res = calibrate(spec, [Data(name, t, u, y)])
    wall = time.perf_counter() - t0
    duration = float(t[-1] - t[0])
    target = TARGET_S.get(round(duration, 1))
    return {"recording_s": round(duration, 4), "samples": int(len(t)), "wall_s": round(wall, 3),
            "target_s": target, "meets_target": None if target is None else wall <= target,
            "iterations": res.method["iterations"], "status": res.method["status"],
            "fitted": list(res.fitted)}
