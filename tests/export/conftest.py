"""Fixtures of tests/export/: skip, saying why, where there is no C compiler or make."""

from __future__ import annotations

import os
import shutil

import pytest


@pytest.fixture(scope="session")
def needs_cc() -> str:
    """The C compiler (``$CC``, else cc, gcc, clang); skip without one or without make."""
    env = os.environ.get("CC")
    cc = next((c for c in ([env] if env else ["cc", "gcc", "clang"]) if shutil.which(c)), None)
    if cc is None:
        pytest.skip("no C compiler ($CC, cc, gcc or clang on PATH): the exported package is C; "
                    "install one (Debian/Ubuntu: apt-get install gcc)")
    if not shutil.which("make"):
        pytest.skip("make not found: install it (Debian/Ubuntu: apt-get install make)")
    return cc
