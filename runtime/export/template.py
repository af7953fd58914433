"""The export's C, CMake and Markdown templates (files in ``templates/``) and their filling."""

from __future__ import annotations

import re
from importlib import resources

TEMPLATES = "templates"
PLACEHOLDER = re.compile(r"@([A-Z0-9_]+)@")


def template_text(name: str) -> str:
    """The text of the template file ``name`` from ``runtime/export/templates/``."""
    return (resources.files("runtime.export") / TEMPLATES / name).read_text(encoding="utf-8")


def fill(text: str, subs: dict[str, str], where: str) -> str:
    """Replace every ``@NAME@``; a placeholder without a value is an internal error."""
    def one(m):
        key = m.group(1)
        if key not in subs:
            raise KeyError(f"internal: template {where} uses @{key}@, which the emitter does not "
                           "define")
        return str(subs[key])
    return PLACEHOLDER.sub(one, text)
