"""The estimator model's scaled discrete CasADi functions, built once per spec, with their mapped
versions, and the vector of constants they take.

Every trajectory-based analysis (:mod:`.trajectory`, :mod:`.gramians`, :mod:`.ekf`, the
observability report) evaluates the same functions
(:func:`modelgen.derive.symbolic.model_functions`) along a trajectory; building them, and each
``map`` / ``mapaccum`` over ``n`` samples, costs more than evaluating them, so they are memoised
here.
"""

from __future__ import annotations

import functools
from typing import Mapping

import casadi as ca
import numpy as np

from ..derive import symbolic
from ..errors import ModelSpecError
from ..spec import ModelSpec


class CompiledModel:
    """The scaled discrete model's CasADi functions and their mapped versions (memoised).

    Attributes
    ----------
    dm : the scaled discrete model (:func:`modelgen.derive.symbolic.discrete_model`)
    fns : dict of casadi.Function
        :func:`modelgen.derive.symbolic.model_functions` of ``dm``, by name.
    p : (n_p,) ndarray
        The spec's constants (:func:`constant_vector`).
    """

    def __init__(self, spec: ModelSpec):
        self.dm = symbolic.discrete_model(spec, scaled=True)
        self.fns = symbolic.model_functions(self.dm)
        self.p = constant_vector(spec)
        self._maps: dict = {}

    def mapped(self, key: str, n: int) -> ca.Function:
        """``fns[key]`` mapped over ``n`` samples (built once)."""
        if (key, n) not in self._maps:
            self._maps[(key, n)] = self.fns[key].map(n)
        return self._maps[(key, n)]

    def accumulated(self, key: str, n: int, n_accum: int) -> ca.Function:
        """``fns[key]`` chained over ``n`` samples by ``mapaccum``, its first ``n_accum``
        outputs fed back (built once)."""
        if (key, n, "acc") not in self._maps:
            self._maps[(key, n, "acc")] = self.fns[key].mapaccum(f"{key}_acc", n, n_accum, {})
        return self._maps[(key, n, "acc")]


@functools.lru_cache(maxsize=16)
def compiled_model(spec: ModelSpec) -> CompiledModel:
    """The :class:`CompiledModel` of ``spec``, built once per spec."""
    return CompiledModel(spec)


def constant_vector(spec: ModelSpec, overrides: Mapping[str, float] | None = None) -> np.ndarray:
    """The constants of ``spec`` in declaration order (SI), some replaced by ``overrides``."""
    values = spec.constant_values()
    for key, val in (overrides or {}).items():
        if key not in values:
            raise ModelSpecError(f"{spec.name}: no constant named {key!r}")
        values[key] = float(val)
    return np.array([values[c.name] for c in spec.constants], dtype=float)
