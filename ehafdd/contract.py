"""The conventions of the contract between the model side and the runtime that both must
agree on: the manifest's format version, the name of a model's single-precision build, and the
per-user cache that compiled libraries and generated variants share."""

from __future__ import annotations

import os
from pathlib import Path

#: The manifest format the model side writes and the runtime reads (3: ``bank_run_flags`` takes
#: a threshold per estimator and parameter).
FORMAT_VERSION = 3

#: A model's single-precision build is generated as ``<model><FLOAT_SUFFIX>``.
FLOAT_SUFFIX = "_f32"


def cache_root() -> Path:
    """The per-user cache: ``$EHAFDD_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehafdd``, else
    ``~/.cache/ehafdd``.  Compiled libraries and generated variants (calibrated constants, model
    files) live here, never in the committed ``generated/``."""
    env = os.environ.get("EHAFDD_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ehafdd"


def samples(seconds: float, dt: float, minimum: int = 0) -> int:
    """``seconds`` as a number of samples of period ``dt``: ``round(seconds / dt)``, at least
    ``minimum`` -- the one conversion of a configured time (persistence, settling, windows,
    warm-up) into samples, in the runtime's numerics and in the export alike.

    Examples
    --------
    >>> samples(0.005, 1e-5, 1), samples(0.0, 1e-5, 1), samples(0.03, 1e-5)
    (500, 1, 3000)
    """
    return max(minimum, int(round(seconds / dt)))
