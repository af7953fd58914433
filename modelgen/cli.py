"""Model-side command implementations (``generate``, ``observability``), called by runtime/cli.py.

Each function takes parsed arguments and returns an exit code; errors are raised as the
package's own exceptions and turned into messages by the CLI.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Mapping

from .errors import ModelSpecError
from .emit.codegen import FLOAT_SUFFIX, emit
from .emit.generate import check, default_generated_dir, emit_all, write
from .models import (CHANGED_MODELS, FLOAT_BUILDS, MODELS, TRUTH_MODELS, get_model,
                     FILE_TRUTHS, load_model_file, shipped_models)
from .analysis.observability import ReportOptions, observability_report
from .report.observability import to_markdown, write_report
from .spec import ModelSpec
from .truth import emit_truth


def resolve_models(names: list[str] | None):
    """Estimator and truth specs for ``--model`` values (names or .py paths); by default the
    paper's models (``MODELS``) and every truth -- :func:`select_models` adds the changed models
    and the float builds that ``generate`` ships."""
    specs, truths = [], []
    if not names:
        specs = [get_model(name) for name in sorted(MODELS)]
        truths = [build() for _, build in sorted(TRUTH_MODELS.items())]
        return specs, truths
    for name in names:
        if name.endswith(".py") or "/" in name:
            specs.extend(load_model_file(name))     # imports the file once, TRUTHS too
            truths.extend(FILE_TRUTHS[str(Path(name))])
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
        specs += [get_model(name) for name in sorted(CHANGED_MODELS)]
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


# -- observability --------------------------------------------------------------------------------

def generate_variant(models: list[str] | None, out: str | None, sample_period: str,
                     out_stream=sys.stdout, precision: str | None = None) -> int:
    """``generate --sample-period S``: emit each model generated for that period into the cache
    (``modelgen.variant``; the folder the other commands run with the same option), and with
    ``out`` also into ``out/<model>/``."""
    from .variant import variant_folder
    if not models:
        raise ModelSpecError("--sample-period: name the model(s) to generate for it with --model "
                             "(e.g. --model eha)")
    for name in models:
        for prec in ([precision] if precision else ["double"]):
            spec = resolve_model(name)
            folder = variant_folder(spec, None, prec, sample_period=sample_period)
            manifest = json.loads((folder / "manifest.json").read_text())
            period = manifest.get("sample_period") or {"T": manifest["T"],
                                                       "discretisation": manifest["discretisation"]}
            where = folder
            if out:
                files = {f"{folder.name}/{p.name}": p.read_text() for p in sorted(folder.iterdir())}
                write(files, Path(out))
                where = Path(out) / folder.name
            print(f"{folder.name}: T = {period['T']:g} s, {period['discretisation']}: {where}",
                  file=out_stream)
    return 0


def resolve_model(name: str) -> ModelSpec:
    """A shipped model by name, or ``path.py`` / ``path.py:NAME`` of a user's model file."""
    if name.endswith(".py") or ".py:" in name or "/" in name:
        path, _, pick = name.partition(".py:")
        path = path + ".py" if pick or not path.endswith(".py") else path
        specs = load_model_file(path)
        if pick:
            chosen = [s for s in specs if s.name == pick]
            if not chosen:
                names = ", ".join(s.name for s in specs)
                raise ModelSpecError(f"--model: {path} declares {names}; got {pick!r}")
            return chosen[0]
        if len(specs) != 1:
            raise ModelSpecError(f"--model: {path} declares several models "
                                 f"({', '.join(s.name for s in specs)}); pick one as {path}:NAME")
        return specs[0]
    return get_model(name)


def observability(model: str | ModelSpec = "eha", json_path: str | None = None,
                  md_path: str | None = None, options: ReportOptions | None = None,
                  out_stream=None, tuning: Mapping | None = None) -> int:
    """``ehafdd observability``: compute the report, write it, return the exit code.

    Parameters
    ----------
    model : str or ModelSpec
        A shipped model's name, ``path.py`` or ``path.py:NAME`` of a model file, or a spec.
    json_path, md_path : str, optional
        Where to write the JSON and the Markdown (the PNG goes beside the Markdown).  Without
        either the Markdown goes to standard output.
    options : ReportOptions, optional
    tuning : mapping, optional
        Bank tuning arrays validated by the runtime's configuration parser (``--config``);
        default the tuning the model declares.

    Returns
    -------
    int
        0 when every estimator is observable along the nominal trajectory and every fault is
        detectable and isolable; 1 otherwise (the report is written either way and the reasons
        are printed to standard error).

    Raises
    ------
    ModelSpecError
        Unknown model, no usable truth model, or options that do not fit (the CLI exits 2).
    """
    out = sys.stdout if out_stream is None else out_stream
    spec = model if isinstance(model, ModelSpec) else resolve_model(model)
    options = options or ReportOptions()
    if tuning is not None:
        options = dataclasses.replace(options, tuning=tuning)
    report = observability_report(spec, options)
    if json_path or md_path:
        for p in write_report(report, json_path, md_path):
            print(f"wrote {p}", file=out)
    else:
        print(to_markdown(report), file=out)
    for w in report["warnings"]:
        print(f"ehafdd observability: warning: {w}", file=sys.stderr)
    failed = (not all(e["observable"] for e in report["estimators"].values())
              or not all(report["isolable"].values()))
    return 1 if failed else 0
