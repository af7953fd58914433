"""Registry of the models shipped with ehafdd, and loading of a user's model file."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Callable

from ..errors import ModelSpecError
from ..spec import ModelSpec
from .eha import eha, eha_linear
from .eha_truth import eha_truth

MODELS: dict[str, Callable[[], ModelSpec]] = {
    "eha": eha,
    "eha_linear": eha_linear,
}

TRUTH_MODELS = {
    "eha_truth": eha_truth,
}


def get_model(name: str) -> ModelSpec:
    """Return the spec of a shipped model by name."""
    try:
        return MODELS[name]()
    except KeyError:
        raise ModelSpecError(f"--model: expected one of {', '.join(sorted(MODELS))} or a path "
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
    module_spec.loader.exec_module(module)
    if hasattr(module, "MODELS"):
        return [build() for _, build in sorted(module.MODELS.items())]
    if hasattr(module, "model"):
        return [module.model()]
    raise ModelSpecError(f"{path}: define MODELS = {{name: builder}} or a function model() "
                         "returning a ModelSpec")
