"""The default bank tunings declared beside the shipped models (``configs/<name>.toml``)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ModelSpecError

TUNING_DIR = Path(__file__).resolve().parent / "configs"


def declared_tuning(name: str) -> dict:
    """The default bank tuning declared beside a shipped model (``configs/<name>.toml``), as data.

    The file is the model's declaration, read as TOML here and written into the manifest; the
    runtime validates it with its parser of bank configurations when it loads the bank.
    """
    path = TUNING_DIR / f"{name}.toml"
    if not path.is_file():
        return {}
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ModelSpecError(f"{path}: not valid TOML: {exc}") from None
