"""The Examples sections of the product's docstrings run as tests (doctest), module by module."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import ehafdd
import modelgen
import runtime


def _modules():
    for pkg in (ehafdd, runtime, modelgen):
        yield pkg.__name__                         # the package's own docstring too
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not info.name.endswith("__main__"):
                yield info.name


MODULES = sorted(_modules())


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"


def test_the_examples_are_collected():
    """Modules whose docstrings carry examples are found (the walk is not silently empty)."""
    finder = doctest.DocTestFinder()
    with_examples = [n for n in MODULES
                     if any(t.examples for t in finder.find(importlib.import_module(n)))]
    assert {"runtime.fdi.stats", "runtime.fdi.diagnosis", "runtime.engine.bank",
            "modelgen.analysis.isolability"} <= set(with_examples)
