"""Registry of the models shipped with ehafdd, and loading of a user's model file."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Callable

from ..errors import ModelSpecError
from ..spec import ModelSpec
from .eha import eha, eha_linear
from .eha_current import eha_current
from .eha_leakage import eha_chambers, eha_leakage, eha_truth_leakage
from .eha_truth import eha_truth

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


def get_model(name: str) -> ModelSpec:
    """Return the spec of a shipped model by name."""
    models = shipped_models()
    try:
        return models[name]()
    except KeyError:
        raise ModelSpecError(f"--model: expected one of {', '.join(sorted(models))} or a path "
                             f"to a .py model file; got {name!r}") from None


def load_model_file(path: str | Path) -> list[ModelSpec]:
    """Import a user's model file and return the specs it declares.

    The file defines ``MODELS``, a dict of name to zero-argument builder, or ``model()``.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelSpecError(f"--model: no model file at {path}")
    module_spec = importlib.util.spec_from_file_location(f"ehafdd_user_model_{path.stem}", path)
    module = importlib.util.module_from_spec(module_spec)
    try:
        module_spec.loader.exec_module(module)
    except ModelSpecError:
        raise
    except SyntaxError as exc:
        raise ModelSpecError(f"{path}, line {exc.lineno}: syntax error: {exc.msg}") from None
    except Exception as exc:  # the user's code: report it as a model error, not a traceback
        raise ModelSpecError(f"{path}: importing the model file raised {type(exc).__name__}: "
                             f"{exc}") from None
    builders = getattr(module, "MODELS", None)
    if builders is None and callable(getattr(module, "model", None)):
        builders = {"model": module.model}
    if not isinstance(builders, dict) or not builders:
        raise ModelSpecError(f"{path}: define MODELS = {{name: builder}} or a function model() "
                             "returning a ModelSpec")
    specs = []
    for name, build in sorted(builders.items()):
        try:
            spec = build()
        except ModelSpecError:
            raise
        except Exception as exc:
            raise ModelSpecError(f"{path}: building model {name!r} raised "
                                 f"{type(exc).__name__}: {exc}") from None
        if not isinstance(spec, ModelSpec):
            raise ModelSpecError(f"{path}: model {name!r} returned {type(spec).__name__}, "
                                 "expected a ModelSpec")
        specs.append(spec)
    return specs
