"""The one template language of every file ehafdd writes from a template: the bank's C
(``modelgen/emit/templates/``), the exported package's C, CMake and README
(``runtime/export/templates/``) and ``report.html`` (``runtime/report/templates/``).

A template is a plain file of its own language (C, Markdown, HTML) with placeholders
``@NAME@`` (upper case, digits, underscores).  :func:`fill` replaces them in one pass, so the
inserted text is never searched again (a value may itself contain ``@``); a placeholder without
a value is an internal error naming the template.  Lines starting with a note prefix (``//@``
in the C templates) are the template's own comments, removed by :func:`template_text`.

Examples
--------
>>> fill("int @NAME@_n = @N@;", {"NAME": "eha", "N": 3}, "example.c")
'int eha_n = 3;'
>>> fill("@MISSING@", {}, "example.c")
Traceback (most recent call last):
...
KeyError: 'internal: template example.c uses @MISSING@, which its filler does not define'
"""

from __future__ import annotations

import re
from importlib import resources

PLACEHOLDER = re.compile(r"@([A-Z0-9_]+)@")


def template_text(package: str, name: str, note_prefix: str | None = None,
                  folder: str = "templates") -> str:
    """The text of the template ``name`` in ``<package>/<folder>/``, without the lines that
    start with ``note_prefix`` (when given)."""
    text = (resources.files(package) / folder / name).read_text(encoding="utf-8")
    if note_prefix is None:
        return text
    return "".join(line for line in text.splitlines(keepends=True)
                   if not line.startswith(note_prefix))


def fill(text: str, subs: dict, where: str) -> str:
    """Replace every ``@NAME@`` of ``text`` by ``str(subs[NAME])``, in one pass.

    Raises
    ------
    KeyError
        A placeholder ``subs`` has no value for (an internal error: the template ``where`` and
        its filler disagree).
    """
    def one(m):
        key = m.group(1)
        if key not in subs:
            raise KeyError(f"internal: template {where} uses @{key}@, which its filler does "
                           "not define")
        return str(subs[key])
    return PLACEHOLDER.sub(one, text)
