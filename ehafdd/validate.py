"""The checks every input file's parser makes of a value: a number (finite, positive, an
integer), a table (with the keys it may have) -- one wording, whichever side reads the file.

Each check takes ``where`` (the file and field, e.g. ``"scen.toml: command.omega"``), the
value, and the error class to raise (the parser's own: ``ScenarioError``, ``ConfigError``, ...;
default :class:`~ehafdd.errors.InputError`).  Messages are ``<where>: expected ..., got
<value>`` (values as :func:`~ehafdd.errors.shown` shows them) and ``<where>.<key>: unknown
key; expected one of ...`` (``<file>: <key>: ...`` for a file's top-level keys).

Examples
--------
>>> number("c.toml: duration_s", 0.5, positive=True)
0.5
>>> number("c.toml: duration_s", -1, positive=True)
Traceback (most recent call last):
...
ehafdd.errors.InputError: c.toml: duration_s: expected a positive number, got -1
>>> table("c.toml: command", {"omega": 18}, allowed=("offset_deg", "omega_rad_s"))
Traceback (most recent call last):
...
ehafdd.errors.InputError: c.toml: command.omega: unknown key; expected one of offset_deg, omega_rad_s
"""

from __future__ import annotations

import math

from .errors import InputError, shown

#: the largest magnitude a number may have where it enters arithmetic (beyond: "out of range")
LIMIT = 1e300


def number(where: str, value, error: type[Exception] = InputError, *, positive: bool = False,
           nonneg: bool = False, integer: bool = False, limit: float | None = None):
    """``value`` as a float (``integer``: an int), or ``error`` naming ``where``.

    Parameters
    ----------
    where : str
        The file and field, prefixing the message.
    value
        The value read (a bool is not a number).
    error : type
        The exception class to raise.
    positive, nonneg : bool
        Require ``> 0`` or ``>= 0``.
    integer : bool
        Require an int (returned as is).
    limit : float, optional
        Refuse magnitudes above it (``out of range``); e.g. :data:`LIMIT`.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{where}: expected {'an integer' if integer else 'a number'}, "
                    f"got {shown(value)}")
    if integer and not isinstance(value, int):
        raise error(f"{where}: expected an integer, got {shown(value)}")
    v = value if integer else float(value)
    if not integer and not math.isfinite(v):
        raise error(f"{where}: expected a finite number, got {shown(value)}")
    if positive and not v > 0:
        raise error(f"{where}: expected a positive number, got {shown(value)}")
    if nonneg and v < 0:
        raise error(f"{where}: expected a number >= 0, got {shown(value)}")
    if limit is not None and abs(v) > limit:
        raise error(f"{where}: value {shown(value)} is out of range")
    return v


def integer(where: str, value, error: type[Exception] = InputError, *, lo: int = 0) -> int:
    """``value`` as an int ``>= lo``, or ``error`` naming ``where``."""
    v = number(where, value, error, integer=True)
    if v < lo:
        raise error(f"{where}: expected an integer >= {lo}, got {shown(value)}")
    return v


def table(where: str, value, error: type[Exception] = InputError,
          allowed=None) -> dict:
    """``value`` as a table (a dict) whose keys are among ``allowed`` (any when None), or
    ``error`` naming ``where`` (and the key)."""
    if not isinstance(value, dict):
        raise error(f"{where}: expected a table, got {shown(value)}")
    if allowed is not None:
        sep = "." if ": " in where else ": "        # a field's key, or a file's top-level key
        for k in value:
            if k not in allowed:
                raise error(f"{where}{sep}{k}: unknown key; expected one of "
                            f"{', '.join(allowed)}")
    return value
