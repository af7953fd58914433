"""One error hierarchy for the model side, the runtime and the command line.

Every error the library raises for a reason a user can fix derives from :class:`EhafddError`
and carries the command line's exit code: :class:`InputError` (a file, field or value a user
gave: exit 2) or :class:`EhafddError` itself (a generated folder that is stale, a compiler
that failed: exit 1).  Messages name the file or field and the fix, never a command-line flag:
the command line adds the flag where it knows which one it was.
"""

from __future__ import annotations

from collections.abc import Mapping

import numbers


class EhafddError(Exception):
    """An error the library reports to a user; ``exit_code`` is what the command line exits
    with (1: something failed or is stale).

    ``field`` names the argument of the library call the error is about (``constants``,
    ``sample_period``, ``model``, ...), when it is one: the message reads ``field: ...`` from
    Python, and the command line shows the option instead (``--sample-period: ...``,
    :meth:`for_command_line`).

    Examples
    --------
    >>> e = InputError("expected a period in seconds; got 'x'", field="sample_period")
    >>> str(e), e.for_command_line()
    ("sample_period: expected a period in seconds; got 'x'", "--sample-period: expected a period in seconds; got 'x'")
    """

    exit_code = 1

    def __init__(self, message: str = "", *, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.field = field

    def __str__(self) -> str:
        return f"{self.field}: {self.message}" if self.field else str(self.message)

    def for_command_line(self, options: Mapping[str, str] | None = None) -> str:
        """The message with the command-line option its ``field`` is (``--sample-period``);
        ``options`` maps the fields whose option is spelled otherwise (``fault_start_s`` is
        ``--fault-start``).

        >>> InputError("9 s is after the end", field="fault_start_s").for_command_line(
        ...     {"fault_start_s": "--fault-start"})
        '--fault-start: 9 s is after the end'
        """
        if not self.field:
            return str(self)
        option = (options or {}).get(self.field) or f"--{self.field.replace('_', '-')}"
        return f"{option}: {self.message}"


class InputError(EhafddError, ValueError):
    """Bad input (a file, a field, a value): the command line exits 2 with the message."""

    exit_code = 2


def shown(value) -> str:
    """A value as an error message shows it: numbers as numbers (``5e-05``, ``inf``, ``3``, not
    ``np.float64(5e-05)``), sequences element by element, anything else as its ``repr``.

    Examples
    --------
    >>> import numpy as np
    >>> shown(np.float64(5e-05)), shown((1, 2.5)), shown([np.int64(3)]), shown("x")
    ('5e-05', '(1, 2.5)', '[3]', "'x'")
    """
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
