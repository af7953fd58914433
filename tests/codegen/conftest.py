"""Fixtures of tests/codegen/: a skip, saying why, where there is no C compiler to build with."""

from __future__ import annotations

import os
import shutil

import pytest


def _compiler() -> str | None:
    """The compiler runtime.contract.build would pick (``$CC``, else cc, gcc, clang), or None."""
    env = os.environ.get("CC")
    for c in ([env] if env else ["cc", "gcc", "clang"]):
        if shutil.which(c):
            return c
    return None


@pytest.fixture(scope="session")
def needs_cc() -> str:
    """Skip the test when no C compiler is found; otherwise the compiler's name."""
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler ($CC, cc, gcc or clang on PATH): the runtime compiles "
                    "generated/ at first use; install one (Debian/Ubuntu: apt-get install gcc)")
    return cc


def pytest_terminal_summary(terminalreporter):
    """Show the worst bank-vs-reference differences that test_reference_ekf.py measured."""
    import sys
    module = next((m for name, m in sys.modules.items()
                   if name.rsplit(".", 1)[-1] == "test_reference_ekf"), None)
    measured = getattr(module, "MEASURED", None)
    if measured:
        width = max(map(len, measured))
        terminalreporter.section("EKF bank vs hand-written references: max relative difference")
        for key, value in sorted(measured.items()):
            terminalreporter.write_line(f"{key:<{width}}  {value:.2e}")
