"""Every public name of the product has a docstring, so the coverage stays at 100 %.

Public: a module-level function or class of ``runtime`` or ``modelgen`` (``generated/`` is not a
package) whose name does not start with ``_``, defined in that module (not imported into it),
and every method, property, classmethod and staticmethod of such a class that does not start
with ``_``, defined in the class itself.  A dataclass without a docstring of its own gets one
from :mod:`dataclasses` (its signature): that counts as missing.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import pkgutil

import ehafdd
import modelgen
import runtime


def _modules():
    for pkg in (ehafdd, runtime, modelgen):
        yield pkg
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not info.name.endswith("__main__"):
                yield importlib.import_module(info.name)


def _class_doc(cls) -> str:
    doc = cls.__dict__.get("__doc__") or ""
    if dataclasses.is_dataclass(cls):
        auto = cls.__name__ + str(inspect.signature(cls)).replace(" -> None", "")
        if doc == auto:                        # the dataclasses module's, not the author's
            return ""
    return doc


def _member_function(member):
    """The function behind a class attribute, or None when it is not a method-like member."""
    if isinstance(member, (staticmethod, classmethod)):
        member = member.__func__
    elif isinstance(member, property):
        member = member.fget
    elif isinstance(member, functools.cached_property):
        member = member.func
    return member if inspect.isfunction(member) else None


def public_names():
    """``(qualified name, docstring)`` of every public name, in walk order."""
    for module in _modules():
        for name, obj in vars(module).items():
            if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if getattr(obj, "__module__", None) != module.__name__:
                continue                       # imported here, counted where it is defined
            qual = f"{module.__name__}.{name}"
            if inspect.isfunction(obj):
                yield qual, obj.__doc__ or ""
                continue
            yield qual, _class_doc(obj)
            for mname, member in vars(obj).items():
                fn = _member_function(member)
                if fn is not None and not mname.startswith("_"):
                    yield f"{qual}.{mname}", fn.__doc__ or ""


NAMES = list(public_names())


def test_every_public_name_has_a_docstring():
    missing = [q for q, doc in NAMES if not doc.strip()]
    assert not missing, (f"{len(missing)} of {len(NAMES)} public names have no docstring "
                         "(write one: what it is for, its parameters where not obvious):\n  "
                         + "\n  ".join(missing))


def test_the_walk_finds_the_public_names():
    """The walk is not silently empty: it finds names of both packages, methods included, and
    reads a dataclass's generated docstring as missing."""
    names = {q for q, _ in NAMES}
    assert len(names) > 400
    assert {"runtime.io.scenario.Scenario", "runtime.io.scenario.load_scenario",
            "runtime.engine.bank.Bank.run", "runtime.io.scenario.Scenario.fault_start_s",
            "modelgen.spec.ModelSpec", "modelgen.spec.ModelSpec.n_x",
            "modelgen.models.get_model"} <= names

    @dataclasses.dataclass
    class Undocumented:
        a: int = 0

    assert _class_doc(Undocumented) == ""
