"""TOML reading with errors that name the file and the line (tomllib on 3.11+, else tomli)."""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(path: str | Path, error: type[Exception]) -> dict:
    """Read a TOML file, raising ``error`` with the path and the fix on any failure.

    Parameters
    ----------
    path : str or Path
        The file.
    error : type of Exception
        Raised for a missing, unreadable, empty or malformed file (e.g. ``ScenarioError``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot be read ({exc})") from None
    if not text.strip():
        raise error(f"{path}: the file is empty; expected TOML (see the README for the schema)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
