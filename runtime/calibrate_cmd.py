"""Runtime side of ``ehafdd calibrate``: reading recordings into arrays, printing the verdict.

Calibration is model-side analysis: ``runtime/cli.py`` hands these arrays to
:mod:`modelgen.analysis.calibration` (the one allowed direction).  This module never imports
modelgen.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import RecordingError
from .io.recording import read_recording


def sha256_file(path) -> str:
    """The sha256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_arrays(path: str, inputs: list[str], measurements: list[str], T: float) -> dict:
    """One recording as the arrays calibration takes (t, inputs, measurements) and its sha256."""
    rec = read_recording(path, inputs + measurements, T)
    t, values = rec.t, rec.data
    n_u = len(inputs)
    return {"name": str(path), "t": t, "u": values[:, :n_u], "y": values[:, n_u:],
            "sha256": sha256_file(path), "path": str(Path(path).resolve()),
            "duration_s": float(t[-1] - t[0])}


def check_paths(recordings: list[str], validate: list[str] | None) -> tuple[list, list]:
    """The fit and validation recordings without duplicates, in the order given.

    Raises
    ------
    RecordingError
        A recording is given both to fit and to ``--validate``.
    """
    paths = list(dict.fromkeys(recordings))
    val_paths = list(dict.fromkeys(validate or []))
    for p in val_paths:
        if p in paths:
            raise RecordingError(f"--validate {p}: this recording is also a fit recording; "
                                 "validate on another one")
    return paths, val_paths


def print_calibration(res, out: dict) -> int:
    """Print the fitted constants and the verdict; the exit code (1 when not accepted)."""
    for name, f in res.fitted.items():
        ch = "" if f["change_rel"] is None else f" ({100 * f['change_rel']:+.2f} % of nominal)"
        print(f"{name} = {f['value']:.6g} +- {f['std']:.2g} {f['unit']}{ch}")
    held = [n for n, h in res.held.items() if "not resolved" in h["why"]]
    if held:
        print(f"held (not identified by these recordings): {', '.join(held)}")
    for rec, f in res.fit_pct.items():
        print(f"{rec}: fit " + ", ".join(f"{m} {v:.2f} %" for m, v in f.items()))
    print(f"wrote {out['constants']}, {out['json']}, {out['markdown']}")
    if res.warnings:
        for w in res.warnings:
            print(f"ehafdd calibrate: warning: {w}", file=sys.stderr)
        print("ehafdd calibrate: warning: constants NOT accepted (written as "
              "constants.rejected.toml); check the recording for a fault", file=sys.stderr)
        return 1
    return 0


def accepted(path) -> bool | None:
    """The ``[calibration] accepted`` flag of a constants file (None when absent/unreadable)."""
    from .io.tomlio import tomllib
    try:
        with open(path, "rb") as fh:
            return (tomllib.load(fh).get("calibration") or {}).get("accepted")
    except (OSError, tomllib.TOMLDecodeError):
        return None
