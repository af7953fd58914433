"""Shared test set-up: the source tree on ``sys.path`` when the project is not installed, the
repository paths, and a runner for the ``python -m runtime`` command line.

``make test`` installs the project editable, so ``import runtime`` works as it is; a bare checkout
(``python -m pytest tests`` with only the dependencies installed) gets the repository root put on
``sys.path`` here, and nowhere else.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

try:
    import runtime  # noqa: F401 -- only: is it importable?
except ImportError:  # not installed: test the source tree
    sys.path.insert(0, str(REPO))


from cli_support import REPO, clean_env, run_cli  # noqa: E402,F401 -- re-exported


@pytest.fixture
def repo() -> Path:
    """The repository root."""
    return REPO


@pytest.fixture
def cli():
    """``cli(args, **env) -> CompletedProcess``: the command line in a subprocess."""
    return run_cli


@pytest.fixture
def generated_copy(tmp_path: Path) -> Path:
    """A private copy of the committed ``generated/`` (without byte-code caches)."""
    dst = tmp_path / "generated"
    shutil.copytree(REPO / "generated", dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst
