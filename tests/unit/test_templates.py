"""One template language for every file written from a template (the bank's C, the exported
package, report.html): ``@NAME@`` filled by :func:`ehafdd.template.fill` in one pass."""

from __future__ import annotations

import re

import pytest

from ehafdd.template import PLACEHOLDER, fill

from cli_support import REPO

FOLDERS = ["modelgen/emit/templates", "runtime/export/templates", "runtime/report/templates"]


def _templates():
    return [p for f in FOLDERS for p in sorted((REPO / f).iterdir()) if p.is_file()]


def test_every_template_speaks_the_one_language():
    files = _templates()
    assert len(files) >= 10
    for p in files:
        if p.name in ("CMakeLists.txt", "Makefile"):    # their own ${VAR} / $(VAR) syntax
            continue
        assert not re.search(r"\$\{?[A-Za-z_]", p.read_text()), f"{p}: a $-placeholder"
    # and no filler of another language in the code
    for p in [*(REPO / "modelgen").rglob("*.py"), *(REPO / "runtime").rglob("*.py")]:
        assert "string import Template" not in p.read_text(), p
    # each folder's templates use placeholders (the report's JS and CSS are inserted whole)
    for f in FOLDERS:
        assert any(PLACEHOLDER.search(p.read_text()) for p in (REPO / f).iterdir()), f


def test_fill_is_one_pass_and_strict():
    # a value containing a placeholder is not filled again
    assert fill("@A@ @B@", {"A": "@B@", "B": 2}, "t") == "@B@ 2"
    with pytest.raises(KeyError, match="template t uses @C@"):
        fill("@C@", {"A": 1}, "t")
    # text that is not a placeholder is left alone (an e-mail, a C comment, lower case)
    assert fill("a@b.c @x@ @", {}, "t") == "a@b.c @x@ @"


def test_every_side_fills_with_the_shared_function():
    from modelgen.emit import codegen
    from runtime.export import template as export_template
    from runtime.report import html
    assert codegen.fill is export_template.fill is html.fill is fill
