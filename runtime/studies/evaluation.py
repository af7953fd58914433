"""Flags, signatures and the diagnosis of a bank's stored estimates (:func:`evaluate_bank`):
the parameter columns, the estimators live at each stored sample and the compiled loop's
flags, handed to :func:`runtime.fdi.residuals.evaluate`."""

from __future__ import annotations

import numpy as np

from ..engine.bank import Bank
from ..fdi.residuals import Evaluation, evaluate


def _parameter_columns(bank: Bank) -> tuple[list[int], np.ndarray, list[str]]:
    params = bank.manifest.parameters
    return ([p.index for p in params], np.array([p.nominal for p in params]),
            [p.fault for p in params])


def _cached_parameter_columns(bank: Bank) -> tuple[list[int], np.ndarray, list[str]]:
    """:func:`_parameter_columns`, made once per bank configuration (read-only nominal)."""
    def make():
        idx, nominal, faults = _parameter_columns(bank)
        nominal.setflags(write=False)
        return tuple(idx), nominal, tuple(faults)
    idx, nominal, faults = bank.cached("parameter_columns", make)
    return list(idx), nominal, list(faults)


def live_mask(bank: Bank, estimates: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(n_t, n_est) bool: the estimators that are live at the stored samples ``k``.

    An estimator is dead while it has diverged (the bank stores its estimates as NaN) and
    while it warms up again after a recovery (the bank re-initialised it: its flags cannot rise
    for the warm-up, as after the start).
    """
    valid = np.isfinite(estimates[:, :, 0]) if estimates.size else np.ones(
        (len(k), len(bank.names)), dtype=bool)
    if valid.all() or len(k) < 2:
        return valid
    warm = bank.manifest.samples(bank.config.residuals.warmup_s)
    live = valid.copy()
    for e in range(valid.shape[1]):
        back = np.flatnonzero(valid[1:, e] & ~valid[:-1, e]) + 1     # rows of re-initialisation
        for r in back:
            live[(k >= k[r]) & (k < k[r] + warm), e] = False
    return live


def evaluate_bank(bank: Bank, t: np.ndarray, estimates: np.ndarray, status, diverged_k,
                  k: np.ndarray, dt: float, enabled: np.ndarray | None = None,
                  flags: np.ndarray | None = None,
                  informed: np.ndarray | None = None) -> Evaluation:
    """Flags, signatures and the diagnosis of a bank's stored estimates.

    Parameters
    ----------
    bank : Bank
        The bank that ran (D-matrix, thresholds and residual settings).
    t : (n_t,) ndarray
        Time of the stored samples, s.
    estimates : (n_t, n_est, n_x) ndarray
        Stored estimates, SI (NaN while an estimator is dead).
    status, diverged_k
        The run's divergence status and samples (:class:`BankRun`).
    k : (n_t,) ndarray
        Sample index of each stored row.
    dt : float
        Time between stored rows, s.
    enabled, flags, informed : ndarray, optional
        Excitation gate per row, the compiled loop's flags (n_t, n_est, n_par) and where the
        estimates are informed; None where not computed.

    Returns
    -------
    Evaluation
        :func:`runtime.fdi.residuals.evaluate` of the parameter columns.
    """
    idx, nominal, _ = _cached_parameter_columns(bank)
    rc = bank.config.residuals
    thresholds = bank.threshold_matrix()            # (n_params, n_est)
    valid = live_mask(bank, estimates, k)
    # the parameter columns as a view where they are contiguous (the residuals are computed from
    # them only when read)
    cols = (slice(idx[0], idx[-1] + 1) if idx and idx == list(range(idx[0], idx[-1] + 1))
            else idx)
    # the compiled loop's flags as they are, (n_t, n_est, n_par): evaluate reads them in D-matrix
    # column order; the candidates of signatures isolated before are kept per configuration
    return evaluate(bank.dmatrix(), t, estimates[:, :, cols], nominal,
                    thresholds, valid, rc.persistence_s, rc.clear_s, rc.settle_s, dt,
                    rc.warmup_s, enabled, flags, memo=bank.cached("isolation_memo", dict),
                    informed=informed)


def _column_order(flags: np.ndarray | None) -> np.ndarray | None:
    """(n_t, n_est, n_par) flags of the compiled loop -> D-matrix columns (parameter-major)."""
    if flags is None:
        return None
    return np.transpose(flags, (0, 2, 1)).reshape(flags.shape[0], -1)
