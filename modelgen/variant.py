"""Calibrated variants of a model: the model emitted with a constants file's values, in the cache.

One function for every verb that takes ``--constants`` (study, paper, diagnose, campaign,
observability, export): :func:`variant_folder` returns the folder of the generated model (C
sources + manifest, like ``generated/<model>/``) with the constants replaced.  It is written into
the user's cache (``$EHAFDD_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehafdd``, else
``~/.cache/ehafdd`` -- the cache ``runtime/build.py`` compiles into), under
``variants/<model>-<key>/<model>/`` with ``key`` the sha256 of the emitted files, and never into
the committed ``generated/``.  The constants are a run-time vector of the generated C, so the
sources are those of the shipped model and the compiled library is shared with it: a cold cache
costs one emission (about 0.2 s) and no extra compilation.

The manifest of a variant carries ``"constants_file": {"path", "sha256"}``, so every result the
runtime writes from it can say which constants it used.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

from ehafdd.contract import cache_root

from .errors import ModelSpecError
from .emit.generate import file_mode
from .spec import ModelSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_constants(path: str | Path) -> dict:
    """Parse a constants file (as ``ehafdd calibrate`` writes it); errors name the file and field.

    Returns ``{"model": str or None, "values": {name: float}, "sha256": str, "path": str}``.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ModelSpecError(f"--constants: no such file {path}") from None
    except OSError as exc:
        raise ModelSpecError(f"--constants: {path} cannot be read ({exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ModelSpecError(f"--constants: {path} is not valid TOML: {exc}") from None
    table = data.get("constants")
    if not isinstance(table, dict) or not table:
        raise ModelSpecError(f"--constants: {path} has no [constants.<name>] tables; write one "
                             "with `ehafdd calibrate` or add e.g. [constants.A] value = 4.5e-3")
    values = {}
    for name, entry in table.items():
        value = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(float(value)):
            raise ModelSpecError(f"--constants: {path}: constants.{name}.value: expected a finite "
                                 f"number in SI, got {value!r}")
        values[name] = float(value)
    model = (data.get("calibration") or {}).get("model")
    return {"model": model, "values": values, "sha256": hashlib.sha256(raw).hexdigest(),
            "path": str(path.resolve())}


def with_constants(spec: ModelSpec, values: dict[str, float], source: str = "--constants"
                   ) -> ModelSpec:
    """``spec`` with constant values replaced; refuses unknown names and the augmented
    parameters' nominals (a calibration must never move them)."""
    names = {c.name for c in spec.constants}
    nominals = {p.nominal for p in spec.parameters}
    for name, value in values.items():
        if name not in names:
            raise ModelSpecError(f"{source}: constants.{name}: model {spec.name!r} has no constant "
                                 f"{name!r}; its constants: {', '.join(sorted(names))}")
        if name in nominals:
            old = spec.constant(name).value
            if value != old:
                raise ModelSpecError(f"{source}: constants.{name}: the nominal of an augmented "
                                     f"parameter stays at its datasheet value {old!r} (a fault "
                                     "would be absorbed into it); remove this entry")
    new = []
    for c in spec.constants:
        if c.name in values:
            v = values[c.name]
            if c.calibrate is not None and not (c.calibrate[0] <= v <= c.calibrate[1]):
                raise ModelSpecError(f"{source}: constants.{c.name}.value: {v!r} {c.unit} is "
                                     f"outside the model's physical range {list(c.calibrate)}")
            c = dataclasses.replace(c, value=v)
        new.append(c)
    return dataclasses.replace(spec, constants=tuple(new))


def constants_spec(spec: ModelSpec, constants_path: str | Path) -> tuple[ModelSpec, dict]:
    """``(spec with the file's constants, the file's identity {path, sha256})``."""
    info = read_constants(constants_path)
    if info["model"] and info["model"] != spec.name.removesuffix("_f32"):
        raise ModelSpecError(f"--constants: {info['path']} was calibrated for model "
                             f"{info['model']!r}, not {spec.name!r}; calibrate this model or pass "
                             f"--model {info['model']}")
    return (with_constants(spec, info["values"], f"--constants {info['path']}"),
            {"path": info["path"], "sha256": info["sha256"]})


def variant_folder(model: str | ModelSpec, constants_path: str | Path,
                   precision: str = "double") -> Path:
    """The generated folder of ``model`` with the constants of ``constants_path``, in the cache.

    ``model`` is a shipped model's name or a spec.  The folder is created atomically (built in
    a temporary folder, renamed into place), keyed by the content hash, and reused when present.
    """
    from .emit.codegen import emit
    from .models import get_model
    spec = get_model(model) if isinstance(model, str) else model
    spec, ident = constants_spec(spec, constants_path)
    files = emit(spec, precision)
    name = next(iter(files)).split("/", 1)[0]
    mkey = f"{name}/manifest.json"
    manifest = json.loads(files[mkey])
    manifest["constants_file"] = ident
    files[mkey] = json.dumps(manifest, indent=2) + "\n"
    h = hashlib.sha256()
    for rel, text in sorted(files.items()):
        h.update(rel.encode() + b"\0" + text.encode("utf-8") + b"\0")
    root = cache_root() / "variants"
    final = root / f"{name}-{h.hexdigest()[:16]}"
    folder = final / name
    if (folder / "manifest.json").is_file():
        return folder
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{name}-"))
    try:
        for rel, text in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text, encoding="utf-8")
            os.chmod(p, file_mode())
        os.chmod(tmp, 0o777 & ~_umask())
        try:
            os.rename(tmp, final)
        except OSError:            # another process published it first
            if not (folder / "manifest.json").is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
