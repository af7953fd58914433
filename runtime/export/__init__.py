"""``ehafdd export``: the on-line FDD of one model as a self-contained C99 package.

See :mod:`runtime.export.package` (the emitter), :mod:`runtime.export.conformance` (the
runtime's expected outputs), :mod:`runtime.export.measure` (sizes, stack, timing) and
``docs/deploying-c.md``.
"""

from .package import export_package

__all__ = ["export_package"]
