"""Errors raised by the model side (declaration, analysis, code generation)."""


class ModelSpecError(ValueError):
    """A model declaration is inconsistent; the message names the field and the fix."""


class GenerateError(RuntimeError):
    """Code generation could not run, or generated/ differs from what the models give."""


def shown(value) -> str:
    """A value as an error message shows it: numbers as numbers (``1e-05``, not
    ``np.float64(1e-05)``), sequences element by element, anything else as its ``repr``.
    (The runtime has the same helper, ``runtime.errors.shown``: the packages import nothing of
    each other.)"""
    import numbers
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, (list, tuple)) or type(value).__name__ == "ndarray":
        items = ", ".join(shown(v) for v in list(value))
        return f"({items})" if isinstance(value, tuple) else f"[{items}]"
    return repr(value)
