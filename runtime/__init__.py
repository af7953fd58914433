"""runtime: compiles the generated C of a model, runs its EKF bank beside the truth simulation,
evaluates residuals, flags and the D-matrix, and drives fault studies.

Its numerics need numpy, ctypes and a C compiler only; it never imports :mod:`modelgen` (the one
exception is ``runtime/cli.py`` handing the model-side verbs to modelgen).  :func:`diagnose`
(:mod:`runtime.frames`) diagnoses a recording -- a file or a pandas DataFrame -- and returns its
results as DataFrames.
"""

from .engine.bank import Bank, BankRun

__all__ = ["Bank", "BankRun", "Diagnosis", "diagnose", "run_frame"]


def __getattr__(name: str):
    """``diagnose``, ``Diagnosis`` and ``run_frame`` from :mod:`runtime.frames`, imported on first
    use (the CLI does not need them)."""
    if name in ("diagnose", "Diagnosis", "run_frame"):
        from . import frames
        return getattr(frames, name)
    raise AttributeError(f"module 'runtime' has no attribute {name!r}")
