"""The covariance of the fitted constants: which candidates the recordings resolve (the
Gauss-Newton covariance, :func:`_select`), and the reported covariance (:func:`_sandwich`): the
sandwich ``B^-1 Omega B^-1`` with ``Omega`` the long-run (Newey-West, Bartlett kernel)
covariance of the score contributions, never below the Gauss-Newton one."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .data import _Prepared
from .model import _Model
from .options import Options


def _bartlett_bandwidth(g: np.ndarray, minimum: int = 1) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth for the Bartlett kernel, at least ``minimum``."""
    n = g.shape[0]
    num = den = 0.0
    for a in range(g.shape[1]):
        x = g[:, a]
        if not np.any(x):
            continue
        rho = float(np.dot(x[1:], x[:-1]) / max(np.dot(x[:-1], x[:-1]), 1e-300))
        rho = min(max(rho, -0.999), 0.999)
        s2 = float(np.var(x[1:] - rho * x[:-1]))
        num += 4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2**2 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    return int(min(max(minimum, math.ceil(1.1447 * (alpha * n) ** (1 / 3))), n // 4))


def _long_run(g: np.ndarray, L: int) -> np.ndarray:
    """Newey-West long-run covariance sum_{|l| < L} (1 - |l|/L) Gamma_l, via FFT."""
    n, k = g.shape
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    Fg = np.fft.rfft(g, nfft, axis=0)
    cross = np.fft.irfft(Fg[:, :, None].conj() * Fg[:, None, :], nfft, axis=0)  # (lag, a, b)
    lags = np.arange(L)
    w = 1 - lags / L
    gam = cross[:L]                                  # Gamma_l[a, b] = sum_t g[t, a] g[t+l, b]
    omega = w[0] * gam[0]
    omega = omega + np.einsum("l,lab->ab", w[1:], gam[1:] + gam[1:].transpose(0, 2, 1))
    return 0.5 * (omega + omega.T)


def _select(md: _Model, sens, candidates: list[int], opt: Options):
    """Drop, one by one, the candidate with the largest scaled std until the rest is resolved."""
    n_s = len(md.names)
    free = list(candidates)
    held = []
    while free:
        nrec = len(sens)
        blocks = []
        for i, (_r, Jw) in enumerate(sens):
            Ji = Jw.reshape(-1, Jw.shape[2])
            B = np.zeros((Ji.shape[0], nrec * n_s + len(free)))
            B[:, i * n_s:(i + 1) * n_s] = Ji[:, :n_s]
            B[:, nrec * n_s:] = Ji[:, [n_s + f for f in free]]
            blocks.append(B)
        J = np.vstack(blocks)
        norms = np.linalg.norm(J, axis=0)
        norms[norms == 0] = 1.0
        Jn = J / norms
        sv = np.linalg.svd(Jn, compute_uv=False)
        cond = float(sv[0] / max(sv[-1], 1e-300))
        s2 = float(np.mean(np.concatenate([r.ravel() for r, _ in sens]) ** 2))
        try:
            cov = np.linalg.inv(J.T @ J) * s2
            std = np.sqrt(np.maximum(np.diag(cov)[nrec * n_s:], 0))
        except np.linalg.LinAlgError:
            std = np.full(len(free), np.inf)
        worst = int(np.argmax(std))
        if std[worst] <= opt.max_scaled_std and cond <= opt.max_condition:
            break
        name = md.const_names[free[worst]]
        held.append({"name": name, "scaled_std": float(std[worst]),
                     "condition": cond, "limit": opt.max_scaled_std,
                     "why": (f"not resolved by this recording: its std would be "
                             f"{std[worst]:.3g} x its scale (limit {opt.max_scaled_std}) with the "
                             f"others fitted (condition number {cond:.3g})")})
        free.pop(worst)
    return free, held


@dataclass(frozen=True)
class _Covariance:
    """The covariance of the fitted constants (scaled, in the order fitted), the recordings'
    nuisance initial states accounted for."""

    std: np.ndarray               # (n_free,) the reported std: the sandwich, inflated to GN
    std_gauss_newton: np.ndarray  # (n_free,) the plain Gauss-Newton std
    correlation: np.ndarray       # (n_free, n_free) of the reported covariance
    bandwidth: int                # the largest Newey-West bandwidth over the recordings, steps


def _sandwich(md: _Model, data: list[_Prepared], sens, free: list[int],
              opt: Options) -> _Covariance:
    """The sandwich covariance with Newey-West meat, per recording, nuisance initial states
    included; no std below its Gauss-Newton value."""
    n_s = len(md.names)
    nrec = len(data)
    k = nrec * n_s + len(free)
    B = np.zeros((k, k))
    Om = np.zeros((k, k))
    Lmax = 0
    for i, (r, Jw) in enumerate(sens):
        G = Jw.shape[0]
        Jb = np.zeros((G, Jw.shape[1], k))
        Jb[:, :, i * n_s:(i + 1) * n_s] = Jw[:, :, :n_s]
        Jb[:, :, nrec * n_s:] = Jw[:, :, [n_s + f for f in free]]
        B += np.einsum("tca,tcb->ab", Jb, Jb)
        g = np.einsum("tca,tc->ta", Jb, r)
        L = _bartlett_bandwidth(g[:, nrec * n_s:],
                                max(1, int(round(opt.nw_min_lag_s / data[i].h))))
        Lmax = max(Lmax, L)
        Om += _long_run(g, L)
    Binv = np.linalg.inv(B)
    cov_nw = Binv @ Om @ Binv
    s2 = float(np.mean(np.concatenate([r.ravel() for r, _ in sens]) ** 2))
    cov_gn = Binv * s2
    sl = slice(nrec * n_s, k)
    # The sandwich at the optimum is biased low in short records (the scores sum to zero), so
    # no std is allowed below its Gauss-Newton value: C = D C_nw D, D = max(1, std_gn / std_nw).
    C = cov_nw[sl, sl]
    std_gn = np.sqrt(np.maximum(np.diag(cov_gn[sl, sl]), 0))
    std_nw = np.sqrt(np.maximum(np.diag(C), 0))
    Dm = np.maximum(1.0, std_gn / np.maximum(std_nw, 1e-300))
    C = C * np.outer(Dm, Dm)
    std_s = np.sqrt(np.maximum(np.diag(C), 0))
    corr = C / np.outer(std_s, std_s)
    return _Covariance(std_s, std_gn, corr, Lmax)
