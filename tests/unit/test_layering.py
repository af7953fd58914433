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


_FLAG = __import__("re").compile(r"(?<![\w-])--[a-z][a-z-]+")
#: The command-line layer, where naming an option is the point (the ``--columns`` option's parser
#: reads the option's own file format).
_COMMAND_LINE = {"runtime/cli.py", "runtime/crossing.py", "modelgen/cli.py",
                 "modelgen/cli_calibrate.py", "runtime/io/columns.py"}


def _raised_text(path: Path):
    """(line, text) of every string constant inside a ``raise`` statement of a module."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for sub in ast.walk(node.exc):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                    yield node.lineno, sub.value


def test_library_errors_name_no_command_line_option():
    """A library error names the argument (``field=``), and the command line shows the option;
    a message spelling ``--fault-start`` would be wrong from Python."""
    found = [f"{p.relative_to(REPO).as_posix()}:{line}: {text!r}"
             for package in ("runtime", "modelgen", "ehafdd") for p in _modules(package)
             if p.relative_to(REPO).as_posix() not in _COMMAND_LINE
             for line, text in _raised_text(p) if _FLAG.search(text)]
    assert found == []
