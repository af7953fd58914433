"""The time-varying linearisation along a trajectory and its observability Gramians.

The sensitivities of the measured outputs to the initial augmented state are products of the
discrete Jacobians ``Phi(k, k0) = F[k-1] ... F[k0]``; collected per measurement they are the
observability Gramians (unweighted) and, weighted by the sensors' noise, the Fisher information
(:func:`estimator_gramian`; its Cramer-Rao bounds are :mod:`.crlb`).  Every array is time first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..derive import symbolic
from ..errors import ModelSpecError, shown
from ..spec import Estimator, ModelSpec
from .discrete import compiled_model
from .trajectory import Trajectory


def linearisation(spec: ModelSpec, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Discrete Jacobians along a trajectory, scaled coordinates.

    Returns
    -------
    F : (n_t, n_x, n_x) ndarray
        ``df/dz`` at ``(z[k], w[k], u[k])``: ``z[k+1] ~ F[k] z[k]``.
    H : (n_t, n_y, n_x) ndarray
        ``dh/dz`` at ``z[k]`` for every measurement (scaled).
    """
    c = compiled_model(spec)
    n, n_x, n_y = traj.n_t, spec.n_x, len(spec.measurements)
    w = traj.w.T if traj.w.size else np.zeros((0, n))
    F = np.asarray(c.mapped("jacobian_F", n)(traj.z.T, w, traj.u.T, c.p))
    _, H = c.mapped("measure", n)(traj.z.T, c.p)
    F = F.reshape(n_x, n, n_x).transpose(1, 0, 2)
    H = np.asarray(H).reshape(n_y, n, n_x).transpose(1, 0, 2)
    return F, H


@dataclass(frozen=True)
class ChunkGramians:
    """Per-measurement Gramians of consecutive chunks of a linearised trajectory.

    ``G[c, j]`` (n_x, n_x) is ``sum_k Phi(k, k_c)' h_j[k]' h_j[k] Phi(k, k_c)`` over the samples
    ``k`` of chunk ``c`` (starting at ``k_c = k0 + c L``), ``Phi_chunk[c]`` the chunk's transition
    ``Phi(k_{c+1}, k_c)``; ``k_start[c]`` the chunk's first sample; ``length[c]`` its sample count.
    """

    G: np.ndarray            # (n_c, n_y, n_x, n_x)
    Phi_chunk: np.ndarray    # (n_c, n_x, n_x)
    k_start: np.ndarray      # (n_c,)
    length: np.ndarray       # (n_c,)

    def window(self) -> np.ndarray:
        """Per-measurement Gramians of the whole span, from its first sample: (n_y, n_x, n_x).

        Notes
        -----
        ``W = sum_c Psi_c' G_c Psi_c`` with ``Psi_0 = I`` and ``Psi_{c+1} = Phi_chunk[c] Psi_c``:
        exact chaining, no inverse of a transition matrix.
        """
        n_c, n_y, n_x, _ = self.G.shape
        W = np.zeros((n_y, n_x, n_x))
        Psi = np.eye(n_x)
        for c in range(n_c):
            W += Psi.T @ self.G[c] @ Psi
            Psi = self.Phi_chunk[c] @ Psi
        return W


def chunk_gramians(F: np.ndarray, H: np.ndarray, chunk: int) -> ChunkGramians:
    """Gramians of consecutive chunks of ``chunk`` samples, computed for all chunks at once.

    Parameters
    ----------
    F : (n_t, n_x, n_x) ndarray
    H : (n_t, n_y, n_x) ndarray
    chunk : int
        Samples per chunk (the last chunk may be shorter).

    Returns
    -------
    ChunkGramians
    """
    n_t, n_x, _ = F.shape
    n_y = H.shape[1]
    if chunk < 1:
        raise ModelSpecError(f"chunk: expected at least 1 sample, got {chunk}")
    n_c = -(-n_t // chunk)
    pad = n_c * chunk - n_t
    if pad:
        F = np.concatenate([F, np.broadcast_to(np.eye(n_x), (pad, n_x, n_x))])
        H = np.concatenate([H, np.zeros((pad, n_y, n_x))])
    Fc = F.reshape(n_c, chunk, n_x, n_x)
    Hc = H.reshape(n_c, chunk, n_y, n_x)
    Phi = np.broadcast_to(np.eye(n_x), (n_c, n_x, n_x)).copy()
    G = np.zeros((n_c, n_y, n_x, n_x))
    for i in range(chunk):
        S = Hc[:, i] @ Phi                         # (n_c, n_y, n_x) output sensitivities
        G += S[..., :, None] * S[..., None, :]
        Phi = Fc[:, i] @ Phi
    k_start = np.arange(n_c) * chunk
    length = np.minimum(chunk, n_t - k_start)
    return ChunkGramians(G, Phi, k_start, length)


def window_gramians(F: np.ndarray, H: np.ndarray, k0: int, n: int, chunk: int = 500) -> np.ndarray:
    """Per-measurement Gramians over ``[k0, k0 + n)`` relative to the state at ``k0``.

    Returns
    -------
    (n_y, n_x, n_x) ndarray
        ``W_j = sum_{k=k0}^{k0+n-1} Phi(k, k0)' h_j[k]' h_j[k] Phi(k, k0)`` (scaled units).
    """
    if k0 < 0 or n < 1 or k0 + n > F.shape[0]:
        raise ModelSpecError(f"window: samples [{k0}, {k0 + n}) are outside the trajectory of "
                             f"{F.shape[0]} samples; shorten the window or lengthen the run")
    return chunk_gramians(F[k0:k0 + n], H[k0:k0 + n], min(chunk, n)).window()


def estimator_gramian(spec: ModelSpec, est: Estimator, per_measurement: np.ndarray,
                      noise_std: Mapping[str, float] | None = None) -> np.ndarray:
    """Combine per-measurement Gramians for one estimator.

    With ``noise_std`` None the unweighted observability Gramian (scaled outputs) is returned;
    otherwise the Fisher information ``sum_j W_j / r_j`` with ``r_j = (sigma_j / scale_j)^2``.

    Parameters
    ----------
    per_measurement : (n_y, n_x, n_x) ndarray
    noise_std : mapping of measurement name to std in SI, optional
    """
    out = np.zeros(per_measurement.shape[1:])
    for j in symbolic.measurement_indices(spec, est):
        m = spec.measurements[j]
        if noise_std is None:
            out += per_measurement[j]
        else:
            sigma = float(noise_std[m.name])
            if not (sigma > 0 and math.isfinite(sigma)):
                raise ModelSpecError(f"{spec.name}.measurements.{m.name}.noise_std: expected a "
                                     f"positive std for the Fisher information, got {shown(sigma)}")
            out += per_measurement[j] / (sigma / m.scale) ** 2
    return 0.5 * (out + out.T)


def singular_summary(W: np.ndarray) -> dict:
    """Smallest and largest singular value and the condition number of a Gramian."""
    s = np.linalg.svd(W, compute_uv=False)
    smin, smax = float(s[-1]), float(s[0])
    return {"min_singular_value": smin, "max_singular_value": smax,
            "condition_number": float(smax / smin) if smin > 0 else math.inf,
            "singular_values": [float(v) for v in s]}
