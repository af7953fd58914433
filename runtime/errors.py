"""Errors raised by the runtime.  Each message says what was expected, what was found, and the fix."""


class ScenarioError(ValueError):
    """A scenario file (or its dict) is malformed."""


class ConfigError(ValueError):
    """A bank configuration is malformed."""


class RecordingError(ValueError):
    """A recording (CSV) is malformed: missing columns, wrong sample period, unsorted time."""


class ManifestError(RuntimeError):
    """generated/<model>/manifest.json is missing or unreadable, or its files do not match it."""


class UnknownModelError(ManifestError):
    """No generated model of that name: a usage error (the CLI exits 2)."""


class StaleGeneratedError(ManifestError):
    """generated/ does not match the manifest or this runtime; regenerate it."""


class BuildError(RuntimeError):
    """The C compiler failed; carries the command, exit code and compiler output."""


class CompilerNotFoundError(BuildError):
    """No C compiler was found."""


def shown(value) -> str:
    """A value as an error message shows it: numbers as numbers (``5e-05``, ``inf``, ``3``, not
    ``np.float64(5e-05)``), sequences element by element, anything else as its ``repr``."""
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
