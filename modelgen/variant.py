"""Variants of a model: the model emitted with a constants file's values and/or for another
sample period, in the cache; and a model file's bank with its truth.

One function for every verb that takes ``--constants``, a model file (``--model PATH.py``) or
``--sample-period`` (study, paper, diagnose, campaign, calibrate, observability, export):
:func:`variant_folder` returns the folder of the generated model (C sources + manifest, like ``generated/<model>/``) with the
constants replaced and/or generated for another sample period (:func:`with_period` chooses the
discretisation from the model's fastest dynamics), or of a model file with its truth beside it.
A variant is a model + constants + sample period, hashed.  It is written into
the user's cache (``$EHAFDD_CACHE_DIR``, else ``$XDG_CACHE_HOME/ehafdd``, else
``~/.cache/ehafdd`` -- the cache ``runtime/build.py`` compiles into), under
``variants/<model>-<key>/<model>/`` with ``key`` the sha256 of the emitted files, and never into
the committed ``generated/``.  The constants are a run-time vector of the generated C, so the
sources are those of the shipped model and the compiled library is shared with it: a cold cache
costs one emission (about 0.2 s) and no extra compilation.

The manifest of a variant carries ``"constants_file": {"path", "sha256"}`` and/or
``"sample_period": {"T", "declared_T", "discretisation", "fastest_rad_s"}``, so every result the
runtime writes from it can say which constants and which period it used.  A period variant's
C differs from the shipped model's (T and the discrete map are baked in), so it is compiled once
into the build cache.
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
        raise ModelSpecError(f"no such file {path}", field="constants") from None
    except OSError as exc:
        raise ModelSpecError(f"{path} cannot be read ({exc})", field="constants") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ModelSpecError(f"{path} is not valid TOML: {exc}", field="constants") from None
    table = data.get("constants")
    if not isinstance(table, dict) or not table:
        raise ModelSpecError(f"{path} has no [constants.<name>] tables; write one "
                             "with `ehafdd calibrate` or add e.g. [constants.A] value = 4.5e-3",
                             field="constants")
    values = {}
    for name, entry in table.items():
        value = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(float(value)):
            raise ModelSpecError(f"{path}: constants.{name}.value: expected a finite "
                                 f"number in SI, got {value!r}", field="constants")
        values[name] = float(value)
    model = (data.get("calibration") or {}).get("model")
    return {"model": model, "values": values, "sha256": hashlib.sha256(raw).hexdigest(),
            "path": str(path.resolve())}


def with_constants(spec: ModelSpec, values: dict[str, float], source: str = "constants"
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
            lo, hi = spec.baseline_bounds()[name]
            if not lo <= value <= hi:
                raise ModelSpecError(f"{source}: constants.{name}.value: {value!r} is outside the "
                                     f"healthy range [{lo:.4g}, {hi:.4g}] of the parameter's "
                                     "baseline: the unit may already be faulty; calibrate it on "
                                     "a fault-free recording of a healthy unit")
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
        raise ModelSpecError(f"{info['path']} was calibrated for model "
                             f"{info['model']!r}, not {spec.name!r}; calibrate this model or run "
                             f"that model (its name, or its model file)",
                             field="constants")
    return (with_constants(spec, info["values"], f"constants file {info['path']}"),
            {"path": info["path"], "sha256": info["sha256"]})


def is_model_file(model) -> bool:
    """Whether ``--model`` names a model file (``path.py`` or ``path.py:NAME``), not a model."""
    text = str(model)
    return text.endswith(".py") or ".py:" in text


def model_file_identity(model: str) -> dict:
    """``{"path", "sha256"}`` of the model file ``--model`` names (``path.py[:NAME]``)."""
    path = Path(str(model).partition(".py:")[0].removesuffix(".py") + ".py").resolve()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ModelSpecError(f"no model file at {path} ({exc.strerror}); pass the path "
                             "of a .py file that defines model() or MODELS",
                             field="model") from None
    return {"path": str(path), "sha256": hashlib.sha256(raw).hexdigest()}


def resolve_with_truth(model: str | ModelSpec):
    """``(spec, its truth spec when declared in the spec's model file, warnings)``.

    A model file's pair is checked against the naming contract (:mod:`modelgen.contract`).
    """
    from .cli import resolve_model
    from .contract import check_pair
    from .models import truth_model
    from .models import TRUTH_MODELS
    spec = resolve_model(model) if isinstance(model, str) else model
    truth, warnings = None, []
    if spec.truth:
        t = truth_model(spec.truth)           # a shipped one, or the file's TRUTHS
        warnings = check_pair(spec, t)
        if spec.truth not in TRUTH_MODELS:
            truth = t
    return spec, truth, warnings


def variant_folder(model: str | ModelSpec, constants_path: str | Path | None = None,
                   precision: str = "double", sample_period: str | float | None = None,
                   dry_run: bool = False) -> Path:
    """The generated folder of ``model`` (with the constants of ``constants_path`` and/or
    generated for ``sample_period``: seconds, or ``S:METHOD[:N]``, :func:`parse_period`), in the
    cache.

    ``model`` is a shipped model's name, a model file (``path.py`` or ``path.py:NAME``) or a
    spec.  A model file's truth, when the file declares it (``TRUTHS``), is generated beside the
    bank (the runtime looks for it there first) and its manifest names the file
    (``"model_file": {"path", "sha256"}``).  The folder is created atomically (built in a
    temporary folder, renamed into place), keyed by the content hash, and reused when present;
    ``dry_run`` returns where it would be without writing it.
    """
    from .emit.codegen import emit
    from .truth import emit_truth
    spec, truth, _ = resolve_with_truth(model)
    original = spec
    ident = None
    if constants_path is not None:
        spec, ident = constants_spec(spec, constants_path)
    period = None
    if sample_period is not None:
        T, method = (parse_period(sample_period) if isinstance(sample_period, str)
                     else (float(sample_period), None))
        declared = spec
        spec = with_period(spec, T, method)
        if spec.T != original.T or spec.discretisation != original.discretisation:
            period = period_record(declared, spec)
    files = emit(spec, precision)
    name = next(iter(files)).split("/", 1)[0]
    mkey = f"{name}/manifest.json"
    manifest = json.loads(files[mkey])
    if ident is not None:
        manifest["constants_file"] = ident
    if period is not None:
        manifest["sample_period"] = period
    if isinstance(model, str) and is_model_file(model):
        manifest["model_file"] = model_file_identity(model)
    files[mkey] = json.dumps(manifest, indent=2) + "\n"
    if truth is not None:
        files.update(emit_truth(truth))
    return _publish(name, files, dry_run)


def _publish(name: str, files: dict[str, str], dry_run: bool = False) -> Path:
    """Write ``files`` under ``variants/<name>-<sha256 of the files>/`` in the cache (once)."""
    h = hashlib.sha256()
    for rel, text in sorted(files.items()):
        h.update(rel.encode() + b"\0" + text.encode("utf-8") + b"\0")
    root = cache_root() / "variants"
    final = root / f"{name}-{h.hexdigest()[:16]}"
    folder = final / name
    if dry_run or (folder / "manifest.json").is_file():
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


# Sub-stepping rule of a bank generated for another period: classical RK4, with as many
# sub-steps per sample that h * rho <= STEP_RHO (rho: the spectral radius of the continuous
# model's Jacobian at its nominal point).  At h * rho = 0.5 RK4's growth factor on the imaginary
# axis is 1 - 1e-4 per step (Euler's: 1 + 0.12) and its phase error 3e-4 rad per step.
STEP_RHO = 0.5


def fastest_dynamics(spec: ModelSpec) -> float:
    """Spectral radius (rad/s) of the continuous model's Jacobian in ``(X, w)`` at its nominal
    point: states and inputs 0, parameters at their nominals, constants as declared.

    Returns
    -------
    float
        ``max |lambda|`` of ``d(xdot, wdot) / d(X, w)``; the fastest mode a discretisation must
        resolve.
    """
    import casadi as ca
    import numpy as np
    from .derive.symbolic import discrete_model
    dm = discrete_model(dataclasses.replace(spec, discretisation="euler"), scaled=False)
    n_x, n_w = dm.z.shape[0], dm.w.shape[0]
    values = spec.constant_values()
    z0 = [0.0] * len(spec.states) + [values[q.nominal] for q in spec.parameters]
    p0 = [c.value for c in spec.constants]
    # the input states' derivative: (w_next - w) / T is exact for the Euler map
    wdot = (dm.w_next - dm.w) / spec.T if n_w else ca.SX(0, 1)
    zw = ca.vertcat(dm.z, dm.w)
    J = ca.Function("J", [dm.z, dm.w, dm.u, dm.p], [ca.jacobian(ca.vertcat(dm.xdot, wdot), zw)])
    Jn = np.array(J(z0, [0.0] * n_w, [0.0] * dm.u.shape[0], p0)).reshape(n_x + n_w, n_x + n_w)
    return float(np.max(np.abs(np.linalg.eigvals(Jn))))


def choose_discretisation(spec: ModelSpec, T: float) -> str:
    """The discretisation of ``spec`` generated for period ``T``: its own at its declared
    period, else ``"rk4:N"`` with ``N = ceil(T * rho / STEP_RHO)`` (:func:`fastest_dynamics`).

    Examples
    --------
    >>> from modelgen.models import get_model
    >>> choose_discretisation(get_model("eha"), 1e-4), choose_discretisation(get_model("eha"), 1e-3)
    ('rk4:1', 'rk4:2')
    """
    if T == spec.T:
        return spec.discretisation
    return f"rk4:{max(1, math.ceil(T * fastest_dynamics(spec) / STEP_RHO - 1e-9))}"


def parse_period(text: str) -> tuple[float, str | None]:
    """``--sample-period S`` or ``S:METHOD[:N]`` -> ``(S, discretisation or None)``.

    Raises
    ------
    ModelSpecError
        Not a positive finite number of seconds, or an unknown method.
    """
    from .spec import parse_discretisation
    head, _, method = str(text).partition(":")
    try:
        T = float(head)
    except ValueError:
        T = math.nan
    if not (math.isfinite(T) and 0 < T <= 1.0):
        raise ModelSpecError(f"expected a period in seconds, 0 < S <= 1, "
                             f"e.g. 1e-4 for 10 kHz; got {text!r}", field="sample_period")
    if method:
        try:
            parse_discretisation(method)
        except ValueError as exc:
            raise ModelSpecError(f"{exc}", field="sample_period") from None
    return T, method or None


def with_period(spec: ModelSpec, T: float, discretisation: str | None = None) -> ModelSpec:
    """``spec`` generated for sample period ``T`` (s): ``T`` replaced and the discretisation
    ``discretisation`` or :func:`choose_discretisation`'s.  Everything else (the tuning's
    ``q_rate`` per sqrt(s), windows and persistence in seconds) is converted by the runtime from
    the manifest's ``T``."""
    if T == spec.T and discretisation in (None, spec.discretisation):
        return spec
    return dataclasses.replace(spec, T=float(T),
                               discretisation=discretisation or choose_discretisation(spec, T))


def period_record(original: ModelSpec, spec: ModelSpec) -> dict:
    """The manifest's ``sample_period`` entry of a period variant."""
    return {"T": spec.T, "declared_T": original.T, "discretisation": spec.discretisation,
            "rate_hz": 1.0 / spec.T, "fastest_rad_s": round(fastest_dynamics(original), 6)}
