"""Helpers the tests import by name (``from cli_support import run_cli``): the repository
root and a runner for the ``python -m runtime`` command line.  A module of its own, because
``from conftest import ...`` picks whichever ``conftest`` was imported first."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def clean_env(**overrides: str) -> dict[str, str]:
    """The environment for a subprocess: ours, without a redirected generated/, plus overrides."""
    env = {k: v for k, v in os.environ.items() if k != "EHAFDD_GENERATED_DIR"}
    env.update(overrides)
    return env


def run_cli(args: list[str], timeout: float = 300, **env: str) -> subprocess.CompletedProcess:
    """Run ``python -m runtime ARGS`` from the repository root (``-m`` puts it on sys.path)."""
    return subprocess.run([sys.executable, "-m", "runtime", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env=clean_env(**env))
