"""Cramer-Rao lower bounds from the Fisher information: the sensor noise that weights it, the
bound on every coordinate and, relative to its nominal, on every augmented parameter.

The Fisher information itself is a noise-weighted Gramian (:func:`.gramians.estimator_gramian`).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from ..errors import ModelSpecError
from ..spec import ModelSpec


def noise_levels(spec: ModelSpec, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Sensor noise std per measurement (SI): the declared ``noise_std``, some overridden."""
    out = {m.name: m.noise_std for m in spec.measurements}
    for key, val in (overrides or {}).items():
        if key not in out:
            raise ModelSpecError(f"noise_std: unknown measurement {key!r}; expected one of "
                                 f"{', '.join(out)}")
        out[key] = float(val)
    return out


def crlb_std(fim: np.ndarray) -> np.ndarray:
    """Cramer-Rao lower bound on the std of every coordinate: ``sqrt(diag(FIM^-1))``.

    A coordinate with a component along the null space of ``FIM`` gets ``inf``; the others are
    taken from the pseudo-inverse on the identifiable subspace (exact when ``FIM`` is regular).

    Parameters
    ----------
    fim : (n, n) ndarray, symmetric positive semi-definite

    Returns
    -------
    (n,) ndarray
    """
    d = np.sqrt(np.clip(np.diag(fim), 0, None))
    n = fim.shape[0]
    out = np.full(n, math.inf)
    live = d > 0
    if not live.any():
        return out
    Ds = 1.0 / d[live]
    Fs = fim[np.ix_(live, live)] * Ds[:, None] * Ds[None, :]   # unit diagonal (Jacobi scaling)
    lam, V = np.linalg.eigh(0.5 * (Fs + Fs.T))
    tol = max(lam[-1], 0) * Fs.shape[0] * 1e3 * np.finfo(float).eps
    keep = lam > tol
    inv_diag = (V[:, keep] ** 2 / lam[keep]).sum(axis=1)
    in_null = (V[:, ~keep] ** 2).sum(axis=1) > 1e-12
    std = np.sqrt(inv_diag) * Ds
    std[in_null] = math.inf
    out[np.flatnonzero(live)] = std
    return out


def parameter_rel_std(spec: ModelSpec, std_scaled: np.ndarray) -> dict[str, float]:
    """Relative std of every augmented parameter (keyed by its fault name) from scaled stds."""
    n_s = len(spec.states)
    values = spec.constant_values()
    return {q.fault: float(std_scaled[n_s + i] * q.scale / values[q.nominal])
            for i, q in enumerate(spec.parameters)}
