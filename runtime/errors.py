"""Errors raised by the runtime.  Each message says what was expected, what was found, and the fix.

They belong to the one hierarchy of :mod:`ehafdd.errors`: a bad file or value is an
:class:`~ehafdd.errors.InputError` (the command line exits 2), a stale or unbuildable generated
model an :class:`~ehafdd.errors.EhafddError` (exit 1).
"""

from ehafdd.errors import EhafddError, InputError, shown

__all__ = ["EhafddError", "InputError", "ScenarioError", "ConfigError", "RecordingError",
           "ManifestError", "UnknownModelError", "StaleGeneratedError", "BuildError",
           "CompilerNotFoundError", "shown"]


class ScenarioError(InputError):
    """A scenario file (or its dict) is malformed."""


class ConfigError(InputError):
    """A bank configuration is malformed."""


class RecordingError(InputError):
    """A recording (CSV) is malformed: missing columns, wrong sample period, unsorted time."""


class ManifestError(EhafddError, RuntimeError):
    """generated/<model>/manifest.json is missing or unreadable, or its files do not match it."""


class UnknownModelError(ManifestError):
    """No generated model of that name: a usage error (the CLI exits 2)."""

    exit_code = 2


class StaleGeneratedError(ManifestError):
    """generated/ does not match the manifest or this runtime; regenerate it."""


class BuildError(EhafddError, RuntimeError):
    """The C compiler failed; carries the command, exit code and compiler output."""


class CompilerNotFoundError(BuildError):
    """No C compiler was found."""
