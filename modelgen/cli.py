"""Model-side command implementations (``generate``, ``observability``), called by runtime/cli.py.

Each function takes parsed arguments and returns an exit code; errors are raised as the
package's own exceptions and turned into messages by the CLI.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import ModelSpecError
from .codegen import FLOAT_SUFFIX, emit
from .generate import check, default_generated_dir, emit_all, write
from .models import (CHANGED_MODELS, FLOAT_BUILDS, MODELS, TRUTH_MODELS, get_model,
                     load_model_file, shipped_models)
from .truth import emit_truth


def resolve_models(names: list[str] | None):
    """Estimator and truth specs for ``--model`` values (names or .py paths); by default the
    paper's models (``MODELS``) and every truth -- :func:`select_models` adds the changed models
    and the float builds that ``generate`` ships."""
    specs, truths = [], []
    if not names:
        specs = [build() for _, build in sorted(MODELS.items())]
        truths = [build() for _, build in sorted(TRUTH_MODELS.items())]
        return specs, truths
    for name in names:
        if name.endswith(".py") or "/" in name:
            specs.extend(load_model_file(name))
        elif name in TRUTH_MODELS:
            truths.append(TRUTH_MODELS[name]())
        else:
            specs.append(get_model(name))
    wanted = {s.truth for s in specs if s.truth}
    for t in sorted(wanted - {t.name for t in truths}):
        if t in TRUTH_MODELS:
            truths.append(TRUTH_MODELS[t]())
    return specs, truths


def emit_models(specs, truths, float_specs=()) -> dict[str, str]:
    """Emit every model (``float_specs`` in single precision); an error names the model."""
    files: dict[str, str] = {}
    jobs = ([(s, "double") for s in specs] + [(t, "truth") for t in truths]
            + [(s, "float") for s in float_specs])
    for spec, kind in jobs:
        try:
            if kind == "truth":
                files.update(emit_truth(spec))
            elif kind == "float":
                files.update(emit(spec, "float"))
            else:
                files.update(emit_all([spec]))
        except ModelSpecError as exc:
            raise type(exc)(f"model {spec.name!r}: {exc}") from None
        except Exception as exc:  # the model's expressions failed inside CasADi
            raise ModelSpecError(f"model {spec.name!r}: generating it failed: "
                                 f"{type(exc).__name__}: {exc}; check its dynamics and measure "
                                 "builders") from None
    return dict(sorted(files.items()))


def select_models(models: list[str] | None, precision: str | None = None):
    """What ``generate`` emits: ``(double specs, truth specs, specs built in single precision)``.

    Without ``--model`` and ``--precision``: everything shipped -- the paper's models, the
    changed models, every truth and the single-precision builds of ``FLOAT_BUILDS``.  With
    ``--precision`` only that precision (``float``: the ``FLOAT_BUILDS``, or the named models, in
    single precision; a name ``<model>_f32`` also means the float build of ``<model>``).
    """
    if precision not in (None, "double", "float"):
        raise ModelSpecError(f"--precision: expected double or float; got {precision!r}")
    if not models:
        specs, truths = resolve_models(None)
        specs += [build() for _, build in sorted(CHANGED_MODELS.items())]
        floats = [get_model(name) for name in FLOAT_BUILDS]
    else:
        shipped = shipped_models()
        plain, floats = [], []
        for name in models:
            base = name[:-len(FLOAT_SUFFIX)] if name.endswith(FLOAT_SUFFIX) else None
            if base in shipped:
                floats.append(get_model(base))
            else:
                plain.append(name)
        specs, truths = resolve_models(plain) if plain else ([], [])
        if precision == "float":
            floats, specs, truths = floats + specs, [], []
        elif precision is None and not plain:
            specs, truths = [], []
    if precision == "float":
        return [], [], floats
    if precision == "double":
        return specs, truths, []
    return specs, truths, floats


def generate(models: list[str] | None, out: str | None, check_only: bool, out_stream=sys.stdout,
             precision: str | None = None) -> int:
    """Write generated/ (or, with ``check_only``, compare it byte for byte and exit 1 if stale)."""
    specs, truths, floats = select_models(models, precision)
    files = emit_models(specs, truths, floats)
    out_dir = Path(out) if out else default_generated_dir()
    names = ([s.name for s in specs] + [t.name for t in truths]
             + [s.name + FLOAT_SUFFIX for s in floats])
    if check_only:
        # extra folders are only reported when checking every shipped model
        result = check(files, out_dir, names)
        if models or precision:
            result = type(result)(result.missing, result.stale,
                                  tuple(e for e in result.extra if not e.endswith("/")))
        for rel in result.missing:
            print(f"missing: {out_dir / rel}", file=out_stream)
        for rel in result.stale:
            print(f"stale:   {out_dir / rel}", file=out_stream)
        for rel in result.extra:
            print(f"extra:   {out_dir / rel}", file=out_stream)
        if result.ok:
            print(f"{out_dir} is up to date ({len(files)} files, models: {', '.join(names)})",
                  file=out_stream)
            return 0
        again = " ".join(f"--model {m}" for m in (models or [])) + (f" --out {out}" if out else "")
        print(f"{out_dir} is stale: run `ehafdd generate{(' ' + again) if again else ''}`"
              + ("" if out else " and commit the result"), file=out_stream)
        return 1
    written = write(files, out_dir)
    print(f"wrote {len(written)} of {len(files)} files to {out_dir} "
          f"(models: {', '.join(names)}; unchanged files left as they were)", file=out_stream)
    return 0


__all__ = ["generate", "resolve_models", "select_models", "emit_models", "ModelSpecError"]
