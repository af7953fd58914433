"""Errors raised by the runtime.  Each message says what was expected, what was found, and the fix."""


class ScenarioError(ValueError):
    """A scenario file (or its dict) is malformed."""


class ConfigError(ValueError):
    """A bank configuration is malformed."""


class RecordingError(ValueError):
    """A recording (CSV) is malformed: missing columns, wrong sample period, unsorted time."""


class ManifestError(RuntimeError):
    """generated/<model>/manifest.json is missing or unreadable, or its files do not match it."""


class StaleGeneratedError(ManifestError):
    """generated/ does not match the manifest or this runtime; regenerate it."""


class BuildError(RuntimeError):
    """The C compiler failed; carries the command, exit code and compiler output."""


class CompilerNotFoundError(BuildError):
    """No C compiler was found."""
