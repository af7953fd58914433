"""Shared test set-up: the source tree on ``sys.path`` when the project is not installed, the
repository paths, and a runner for the ``python -m runtime`` command line.

``make test`` installs the project editable, so ``import runtime`` works as it is; a bare checkout
(``python -m pytest tests`` with only the dependencies installed) gets the repository root put on
``sys.path`` here, and nowhere else.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

try:
    import runtime  # noqa: F401 -- only: is it importable?
except ImportError:  # not installed: test the source tree
    sys.path.insert(0, str(REPO))


def clean_env(**overrides: str) -> dict[str, str]:
    """The environment for a subprocess: ours, without a redirected generated/, plus overrides."""
    env = {k: v for k, v in os.environ.items() if k != "EHAFDD_GENERATED_DIR"}
    env.update(overrides)
    return env


def run_cli(args: list[str], timeout: float = 300, **env: str) -> subprocess.CompletedProcess:
    """Run ``python -m runtime ARGS`` from the repository root (``-m`` puts it on sys.path)."""
    return subprocess.run([sys.executable, "-m", "runtime", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env=clean_env(**env))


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
