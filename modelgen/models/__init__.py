"""Registry of the models shipped with ehafdd, and loading of a user's model file."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path
from typing import Callable

from ..errors import ModelSpecError
from ..spec import ModelSpec
from .eha import eha, eha_linear, eha_valve2
from .eha_current import eha_current
from .eha_flow import eha_flow, eha_flow_valve2
from .eha_leakage import eha_chambers, eha_leakage, eha_truth_leakage
from .eha_truth import eha_truth
from .tuning import TUNING_DIR, declared_tuning  # noqa: F401 (re-exported: the registry's API)

# The paper's estimator models.
MODELS: dict[str, Callable[[], ModelSpec]] = {
    "eha": eha,
    "eha_linear": eha_linear,
}

# Model changes the paper leaves open, declared beside it (generated and checked like MODELS).
CHANGED_MODELS: dict[str, Callable[[], ModelSpec]] = {
    "eha_current": eha_current,
    "eha_leakage": eha_leakage,
    "eha_chambers": eha_chambers,
    "eha_flow": eha_flow,
    "eha_valve2": eha_valve2,
    "eha_flow_valve2": eha_flow_valve2,
}

TRUTH_MODELS = {
    "eha_truth": eha_truth,
    "eha_truth_leakage": eha_truth_leakage,
}

# Models whose bank is also shipped in single precision, as generated/<name>_f32/.
FLOAT_BUILDS: tuple[str, ...] = ("eha", "eha_current")


def shipped_models() -> dict[str, Callable[[], ModelSpec]]:
    """Every shipped estimator model: the paper's and the changed ones, by name."""
    return {**MODELS, **CHANGED_MODELS}


def with_declared_tuning(spec: ModelSpec) -> ModelSpec:
    """``spec`` with the tuning file of its name (``configs/<name>.toml``) when there is one;
    else the tuning the spec carries (a model derived from a shipped one keeps its parent's)."""
    tuning = declared_tuning(spec.name)
    return dataclasses.replace(spec, tuning=tuning) if tuning else spec


def get_model(name: str | Path) -> ModelSpec:
    """The spec of a model: a shipped model by name (with its declared tuning), or a model file
    of one's own, ``path.py`` or ``path.py:NAME`` (the file's model ``NAME`` when it declares
    several).

    Parameters
    ----------
    name : str or Path
        A shipped model's name, or the path of a ``.py`` model file (optionally ``:NAME``).

    Returns
    -------
    ModelSpec

    Raises
    ------
    ModelSpecError
        No such shipped model or file, the file fails to import or declares no model, or it
        declares several and none was picked.

    Examples
    --------
    >>> get_model("eha").name
    'eha'
    """
    text = str(name)
    if isinstance(name, Path) or text.endswith(".py") or ".py:" in text:
        return _model_from_file(text)
    models = shipped_models()
    try:
        build = models[text]
    except KeyError:
        raise ModelSpecError(f"expected one of {', '.join(sorted(models))} or a path "
                             f"to a .py model file; got {text!r}", field="model") from None
    return with_declared_tuning(build())


def _model_from_file(text: str) -> ModelSpec:
    """``path.py`` or ``path.py:NAME``: the one model of the file, or the one named."""
    path, _, pick = text.partition(".py:")
    path = path + ".py" if pick or not path.endswith(".py") else path
    specs = load_model_file(path)
    if pick:
        chosen = [s for s in specs if s.name == pick]
        if not chosen:
            raise ModelSpecError(f"{path} declares {', '.join(s.name for s in specs)}; "
                                 f"got {pick!r}", field="model")
        return chosen[0]
    if len(specs) != 1:
        raise ModelSpecError(f"{path} declares several models "
                             f"({', '.join(s.name for s in specs)}); pick one as {path}:NAME",
                             field="model")
    return specs[0]


def user_traceback(exc: BaseException) -> str:
    """The traceback of an error a user's model file raised, from its first frame outside
    modelgen and the import machinery on (what the user's own code called included), as
    Python prints it; empty without such a frame."""
    import traceback
    own = str(Path(__file__).resolve().parents[1])          # modelgen/
    frames = traceback.extract_tb(exc.__traceback__)
    first = next((i for i, f in enumerate(frames)
                  if not f.filename.startswith((own, "<frozen")) and "importlib" not in f.filename),
                 None)
    if first is None:
        return ""
    return ("Traceback (most recent call last):\n"
            + "".join(traceback.format_list(frames[first:])).rstrip("\n"))


def _raised(path: Path, doing: str, exc: Exception) -> ModelSpecError:
    """A model error for an exception of the user's code: what it was doing, the exception,
    and the user's part of the traceback."""
    tb = user_traceback(exc)
    return ModelSpecError(f"{path}: {doing} raised {type(exc).__name__}: {exc}"
                          + (f"\n{tb}" if tb else ""))


def _import_file(path: Path):
    """Import a user's model file as a module; its errors become model errors."""
    if not path.is_file():
        raise ModelSpecError(f"no model file at {path}", field="model")
    module_spec = importlib.util.spec_from_file_location(f"ehafdd_user_model_{path.stem}", path)
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except ModelSpecError:
        raise
    except SyntaxError as exc:
        raise ModelSpecError(f"{path}, line {exc.lineno}: syntax error: {exc.msg}") from None
    except Exception as exc:  # the user's code: a model error, with the user's traceback
        raise _raised(path, "importing the model file", exc) from None
    return module


def load_model_file(path: str | Path) -> list[ModelSpec]:
    """Import a user's model file and return the estimator specs it declares.

    The file defines ``MODELS``, a dict of name to zero-argument builder, or ``model()``; it may
    also define ``TRUTHS`` (name to builder of a :class:`~modelgen.truth.TruthSpec`), the truth
    models its fault studies simulate (see :func:`load_truths_file`).
    """
    path = Path(path)
    module = _import_file(path)
    builders = getattr(module, "MODELS", None)
    if builders is None and callable(getattr(module, "model", None)):
        builders = {"model": module.model}
    if not isinstance(builders, dict) or not builders:
        raise ModelSpecError(f"{path}: define MODELS = {{name: builder}} or a function model() "
                             "returning a ModelSpec")
    specs = _build_all(path, builders, "model", ModelSpec)
    FILE_TRUTHS[str(path)] = load_truths_file(path, module)
    for truth in FILE_TRUTHS[str(path)]:
        USER_TRUTHS[truth.name] = truth
    return specs


def _build_all(path: Path, builders: dict, what: str, cls) -> list:
    """Call each builder of a user's file (name order); its errors become model errors."""
    out = []
    for name, build in sorted(builders.items()):
        try:
            obj = build()
        except ModelSpecError:
            raise
        except Exception as exc:  # the user's code: a model error, with the user's traceback
            raise _raised(path, f"building {what} {name!r}", exc) from None
        if not isinstance(obj, cls):
            raise ModelSpecError(f"{path}: {what} {name!r} returned {type(obj).__name__}, "
                                 f"expected a {cls.__name__}")
        out.append(obj)
    return out


# Truth models declared in user model files loaded in this process (``TRUTHS``), by name: a
# user's estimator model may name its own truth (``truth=``) for its reports and studies.
USER_TRUTHS: dict = {}
FILE_TRUTHS: dict = {}        # path of a loaded model file -> the truths it declared


def truth_model(name: str):
    """A truth spec by name: shipped, or declared in a user model file loaded before."""
    if name in TRUTH_MODELS:
        return TRUTH_MODELS[name]()
    if name in USER_TRUTHS:
        return USER_TRUTHS[name]
    raise ModelSpecError(f"truth model {name!r}: expected one of "
                         f"{', '.join(sorted([*TRUTH_MODELS, *USER_TRUTHS]))} (a user's truth is "
                         "declared in TRUTHS of its model file)")


def load_truths_file(path: str | Path, module=None) -> list:
    """The truth specs a user's model file declares in ``TRUTHS`` (none: an empty list)."""
    from ..truth import TruthSpec
    path = Path(path)
    module = module or _import_file(path)
    builders = getattr(module, "TRUTHS", None) or {}
    if not isinstance(builders, dict):
        raise ModelSpecError(f"{path}: TRUTHS must be a dict {{name: builder}}")
    return _build_all(path, builders, "truth", TruthSpec)
