"""Errors raised by the model side (declaration, analysis, code generation).

They belong to the one hierarchy of :mod:`ehafdd.errors` (shared with the runtime, importing
neither side): a model declaration or a model-side input that is wrong is an
:class:`~ehafdd.errors.InputError` (the command line exits 2).
"""

from ehafdd.errors import EhafddError, InputError, shown

__all__ = ["EhafddError", "InputError", "ModelSpecError", "GenerateError", "shown"]


class ModelSpecError(InputError):
    """A model declaration is inconsistent; the message names the field and the fix."""


class GenerateError(EhafddError, RuntimeError):
    """Code generation could not run, or generated/ differs from what the models give."""
