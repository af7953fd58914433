"""Model-side command implementations (``generate``, ``observability``), called by runtime/cli.py.

Each function takes parsed arguments and returns an exit code; errors are raised as the
package's own exceptions and turned into messages by the CLI.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import ModelSpecError
from .generate import check, default_generated_dir, emit_all, write
from .models import MODELS, TRUTH_MODELS, get_model, load_model_file
from .truth import emit_truth


def resolve_models(names: list[str] | None):
    """Estimator and truth specs for ``--model`` values (names or .py paths); all by default."""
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


def emit_models(specs, truths) -> dict[str, str]:
    """Emit every model; an error names the model it came from."""
    files: dict[str, str] = {}
    for spec in list(specs) + list(truths):
        try:
            files.update(emit_all([spec]) if spec in specs else emit_truth(spec))
        except ModelSpecError as exc:
            raise type(exc)(f"model {spec.name!r}: {exc}") from None
        except Exception as exc:  # the model's expressions failed inside CasADi
            raise ModelSpecError(f"model {spec.name!r}: generating it failed: "
                                 f"{type(exc).__name__}: {exc}; check its dynamics and measure "
                                 "builders") from None
    return dict(sorted(files.items()))


def generate(models: list[str] | None, out: str | None, check_only: bool, out_stream=sys.stdout) -> int:
    """Write generated/ (or, with ``check_only``, compare it byte for byte and exit 1 if stale)."""
    specs, truths = resolve_models(models)
    files = emit_models(specs, truths)
    out_dir = Path(out) if out else default_generated_dir()
    names = [s.name for s in specs] + [t.name for t in truths]
    if check_only:
        # extra folders are only reported when checking every shipped model
        result = check(files, out_dir, names)
        if models:
            result = type(result)(result.missing, result.stale,
                                  tuple(e for e in result.extra if not e.endswith("/")))
        for rel in result.missing:
            print(f"missing: {out_dir / rel}", file=out_stream)
        for rel in result.stale:
            print(f"stale:   {out_dir / rel}", file=out_stream)
        for rel in result.extra:
            print(f"extra:   {out_dir / rel}", file=out_stream)
        if result.ok:
            print(f"generated/ is up to date ({len(files)} files, models: {', '.join(names)})",
                  file=out_stream)
            return 0
        print("generated/ is stale: run `ehafdd generate` and commit the result", file=out_stream)
        return 1
    written = write(files, out_dir)
    print(f"wrote {len(written)} of {len(files)} files to {out_dir} "
          f"(models: {', '.join(names)}; unchanged files left as they were)", file=out_stream)
    return 0


__all__ = ["generate", "resolve_models", "emit_models", "ModelSpecError"]
