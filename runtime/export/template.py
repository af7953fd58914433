"""The export's C, CMake and Markdown templates (files in ``templates/``) and their filling,
in the one template language (:mod:`ehafdd.template`: ``@NAME@``)."""

from __future__ import annotations

from ehafdd.template import PLACEHOLDER, fill  # noqa: F401  (the export's filling: the shared one)
from ehafdd.template import template_text as _template_text


def template_text(name: str) -> str:
    """The text of the template file ``name`` from ``runtime/export/templates/``."""
    return _template_text("runtime.export", name)
