"""Model-side helpers of ``ehafdd calibrate`` and ``--constants`` (called by runtime/cli.py)."""

from __future__ import annotations

import json
from pathlib import Path

from .spec import ModelSpec


def resolve_spec(model: str) -> ModelSpec:
    """A shipped model by name, or ``path.py`` / ``path.py:NAME`` of a user's model file."""
    from .cli import resolve_model
    return resolve_model(model)


def period_spec(model: str | ModelSpec, sample_period: str) -> ModelSpec:
    """``--sample-period``: the model (name, ``path.py`` or spec) generated for that period
    (:func:`modelgen.variant.with_period`)."""
    from .variant import parse_period, with_period
    spec = resolve_spec(model) if isinstance(model, str) else model
    return with_period(spec, *parse_period(sample_period))


def observability_with_constants(cli, model: str | ModelSpec, constants: str, json_path,
                                 md_path, **kwargs) -> int:
    """``ehafdd observability --constants``: the report of the model with the calibrated
    constants; the JSON and Markdown name the constants file (path and sha256)."""
    from .emit.generate import write
    from .variant import constants_spec
    spec, ident = constants_spec(resolve_spec(model) if isinstance(model, str) else model,
                                 constants)
    code = cli(spec, json_path, md_path, **kwargs)
    from .variant import is_model_file, model_file_identity
    model_file = model_file_identity(model) if is_model_file(model) else None
    if json_path and Path(json_path).is_file():
        data = json.loads(Path(json_path).read_text())
        data["constants_file"] = ident
        if model_file:
            data["model_file"] = model_file
        write({Path(json_path).name: json.dumps(data, indent=2) + "\n"}, Path(json_path).parent)
    if md_path and Path(md_path).is_file():
        text = Path(md_path).read_text()
        note = (f"\n\nConstants from `{ident['path']}` (sha256 {ident['sha256']})"
                + (f"; model file `{model_file['path']}` (sha256 {model_file['sha256']})"
                   if model_file else "") + ".\n")
        write({Path(md_path).name: text.rstrip("\n") + note}, Path(md_path).parent)
    return code
