"""runtime: compiles the generated C of a model, runs its EKF bank beside the truth simulation,
evaluates residuals, flags and the D-matrix, and drives fault studies.

Its numerics need numpy, ctypes and a C compiler only; it never imports :mod:`modelgen` (the one
exception is ``runtime/cli.py`` handing the model-side verbs to modelgen).
"""

from .engine.bank import Bank, BankRun

__all__ = ["Bank", "BankRun"]
