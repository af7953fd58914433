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


NO_TUNING = ("q_rate 0 for every state (the random walks {params} never move: no process fault "
             "is found), p0_std 1, r_std the sensors' noise_std, thresholds 0.3")


def check_models(specs, truths) -> list[str]:
    """The naming contract of every model and its truth (:func:`modelgen.contract.check_pair`),
    and whether each declares a tuning; returns the warnings, raises on a mismatch.

    Raises
    ------
    ModelSpecError
        A model names a truth that is neither shipped nor declared beside it, or a pair breaks
        the naming contract (the message names the field and the fix).
    """
    from .contract import check_pair
    from .models import truth_model
    by_name = {t.name: t for t in truths}
    warnings = []
    for spec in specs:
        if spec.truth:
            truth = by_name.get(spec.truth)
            if truth is None:
                try:
                    truth = truth_model(spec.truth)
                except ModelSpecError as exc:
                    raise ModelSpecError(f"{spec.name}.truth: {exc}; declare it in TRUTHS of the "
                                         "model file or name a shipped one") from None
            warnings += check_pair(spec, truth)
        if not spec.tuning:
            params = ", ".join(p.name for p in spec.parameters) or "(none)"
            warnings.append(f"{spec.name}: declares no tuning (ModelSpec.tuning) and derives from "
                            "no shipped model: its bank runs with the defaults, "
                            + NO_TUNING.format(params=params)
                            + "; declare tuning= in the spec or pass --config to every command")
    return warnings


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


def generate(models: list[str] | None, out: str | None, check_only: bool, out_stream=None,
             precision: str | None = None) -> int:
    """Write generated/ (or, with ``check_only``, compare it byte for byte and exit 1 if stale)."""
    out_stream = sys.stdout if out_stream is None else out_stream
    specs, truths, floats = select_models(models, precision)
    if models:                 # the models named on the command line: their pairs, their tuning
        for w in check_models(specs + list(floats), truths):
            print(f"ehafdd generate: warning: {w}", file=sys.stderr)
    from .variant import is_model_file
    if models and out is None and all(is_model_file(m) for m in models):
        return _generate_into_cache(models, check_only, out_stream, precision)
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


def _generate_into_cache(models, check_only: bool, out_stream, precision) -> int:
    """``generate --model FILE.py`` without ``--out``: into the content-keyed cache, where every
    command taking ``--model FILE.py`` finds it (nothing is written into the package)."""
    from .variant import cache_root, model_file_identity, variant_folder
    precisions = [precision or "double"]    # a float build on demand: --precision float
    code = 0
    for m in models:
        for prec in precisions:
            if check_only:
                folder = variant_folder_path(m, prec)
                ok = (folder / "manifest.json").is_file()
                print(f"{'up to date' if ok else 'missing'}: {folder}", file=out_stream)
                code = code or (0 if ok else 1)
                continue
            folder = variant_folder(m, None, prec)
            ident = model_file_identity(m)
            print(f"generated {folder.name} ({prec}) of {ident['path']} (sha256 "
                  f"{ident['sha256'][:12]}) into the cache: {folder}; every command takes "
                  f"--model {m}", file=out_stream)
    if check_only and code:
        print(f"run `ehafdd generate --model {' --model '.join(models)}` (cache: "
              f"{cache_root()})", file=out_stream)
    return code


def variant_folder_path(model: str, precision: str = "double") -> Path:
    """Where :func:`modelgen.variant.variant_folder` puts ``model`` (without writing it)."""
    from . import variant
    return variant.variant_folder(model, None, precision, dry_run=True)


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
    """A shipped model by name, or ``path.py`` / ``path.py:NAME`` of a user's model file
    (:func:`modelgen.models.get_model`)."""
    if "/" in name and not (name.endswith(".py") or ".py:" in name):
        name = name + ".py"
    return get_model(name)


def observability(model: str | ModelSpec = "eha", json_path: str | None = None,
                  md_path: str | None = None, options: ReportOptions | None = None,
                  out_stream=None, tuning: Mapping | None = None,
                  operating_point: Mapping | None = None, check=None) -> int:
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
    operating_point : mapping, optional
        What to analyse instead of the default command (``--scenario``, read by the runtime's
        scenario parser): ``command`` ``(offset, amplitude, omega_rad_s)`` in the truth's
        command unit, ``duration_s``, ``plant`` (the truth's run-time vector or None),
        ``scenario`` (its path) and ``name``.
    check : callable, optional
        ``check(report) -> {constant: result}``: the robustness section's tolerances checked
        by simulation (the runtime's compiled bank with the configuration in use, handed over
        by the CLI: :func:`modelgen.analysis.robustness.with_simulated` merges them).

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
    if operating_point is not None:
        from ehafdd.command import Command
        op = operating_point
        plant = op.get("plant")
        options = dataclasses.replace(options, command=Command(*map(float, op["command"])),
                                      duration=float(op["duration_s"]),
                                      plant=None if plant is None else tuple(plant))
    report = observability_report(spec, options)
    if check is not None and report.get("robustness"):
        from .analysis.robustness import weakest_warning, with_simulated
        before = weakest_warning(report["robustness"])      # replaced by the simulated one
        report["robustness"], warns = with_simulated(report["robustness"], check(report))
        report["warnings"] = [w for w in report["warnings"] if w != before] + warns
    if operating_point is not None:
        report["scenario"] = {k: operating_point.get(k) for k in ("scenario", "name")}
    from .variant import is_model_file, model_file_identity
    if isinstance(model, str) and is_model_file(model):
        report["model_file"] = model_file_identity(model)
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


def tune(model: str | ModelSpec, out: str, magnitudes: Mapping[str, float] | None = None,
         out_stream=None) -> int:
    """``ehafdd tune``: a first bank configuration from the observability report.

    Parameters
    ----------
    model : str or ModelSpec
        A shipped model's name, ``path.py`` or ``path.py:NAME``, or a spec.
    out : str
        The configuration file to write (TOML, atomically).
    magnitudes : mapping, optional
        Fault (or parameter) name -> smallest relative change to detect.

    Returns
    -------
    int
        0; the reasons of the tuning are printed and written as comments.

    Raises
    ------
    ModelSpecError
        Unknown model, fault or magnitude (the CLI exits 2).
    """
    import tomli_w
    from .analysis.tuning import first_tuning
    stream = sys.stdout if out_stream is None else out_stream
    spec = model if isinstance(model, ModelSpec) else resolve_model(model)
    report = observability_report(spec, ReportOptions(ekf=False, robustness=False,
                                                      empirical=False, sweep_amplitudes=(),
                                                      sweep_omegas=()))
    config, reasons = first_tuning(spec, report, dict(magnitudes or {}))
    head = [f"# A first tuning of {spec.name}, written by `ehafdd tune` from its observability",
            "# report (CRLB over the run and over 50 ms windows) and the faults to detect.",
            *[f"# {r}" for r in reasons], ""]
    path = Path(out)
    write({path.name: "\n".join(head) + tomli_w.dumps(config)}, path.parent)
    for r in reasons:
        print(r, file=stream)
    print(f"wrote {path}", file=stream)
    return 0
