"""modelgen: symbolic models (CasADi SX, SymPy cross-checks), exact Jacobians, observability
analysis and deterministic C code generation for the ehafdd EKF banks.

This package never imports :mod:`runtime`; the contract between the two is the files it writes
to ``generated/``.
"""
