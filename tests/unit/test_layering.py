"""The wall between the packages, read from the sources: the runtime imports modelgen in one
module only (:mod:`runtime.crossing`, which the CLI calls), modelgen never imports the runtime,
and the shared layer :mod:`ehafdd` (its modules other than the lazy public API) imports neither."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _imports(path: Path) -> set[str]:
    """Top-level package names a module imports (absolute imports; relative ones stay inside)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _modules(package: str):
    return sorted((REPO / package).rglob("*.py"))


def test_only_the_crossing_imports_modelgen():
    crossing = [p.relative_to(REPO).as_posix() for p in _modules("runtime")
                if "modelgen" in _imports(p)]
    assert crossing == ["runtime/crossing.py"]


def test_modelgen_never_imports_the_runtime():
    assert [p for p in _modules("modelgen") if "runtime" in _imports(p)] == []


def test_the_shared_layer_imports_neither_side():
    shared = [p for p in _modules("ehafdd") if p.name != "__init__.py"]
    assert shared, "ehafdd/ has modules besides its public API"
    for p in shared:
        assert not {"runtime", "modelgen", "numpy", "casadi"} & _imports(p), p


def test_the_check_sees_an_import(tmp_path):
    # the scanner itself: an import in a function body and a from-import both count
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from modelgen.cli import generate\n    import runtime.cli\n")
    assert _imports(f) == {"modelgen", "runtime"}
