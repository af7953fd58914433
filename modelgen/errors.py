"""Errors raised by the model side (declaration, analysis, code generation)."""


class ModelSpecError(ValueError):
    """A model declaration is inconsistent; the message names the field and the fix."""


class GenerateError(RuntimeError):
    """Code generation could not run, or generated/ differs from what the models give."""
