"""Running the compiled EKF bank (or any of its estimators) on arrays of inputs and measurements.

One call of the generated ``<model>_bank_run`` processes a whole chunk of samples in C; this
module only prepares arrays, carries the filter state between chunks, and converts the scaled
estimates back to SI using the manifest's scales.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import BankConfig, load_config
from .loader import bind, c_ptr, load_library


@dataclass(frozen=True)
class BankRun:
    """Histories of one run; time first.  ``k`` are the global sample indices stored.

    ``z`` (n_t, n_est, n_x) scaled estimates; ``x`` the same in SI; ``P`` (n_t, n_est, n_x, n_x)
    scaled covariance or None; ``nu`` (n_t, n_est, n_y) scaled innovations (NaN where the
    estimator does not use a measurement or it was missing); ``nis`` (n_t, n_est) normalised
    innovation squared; ``status`` (n_est,) divergence bits; ``diverged_k`` (n_est,) sample index
    of divergence or -1; ``missing`` (n_est, n_y) counts of skipped measurement updates;
    ``missing_inputs`` (n_est, n_u) counts of input samples replaced by the previous one.
    """

    k: np.ndarray
    z: np.ndarray
    x: np.ndarray
    P: np.ndarray | None
    nu: np.ndarray
    nis: np.ndarray
    status: np.ndarray
    diverged_k: np.ndarray
    missing: np.ndarray
    missing_inputs: np.ndarray
    state: np.ndarray


class Bank:
    """A loaded EKF bank of one generated model.

    Parameters
    ----------
    model : str
        Name of the model folder in ``generated/``.
    config : BankConfig or str or Path, optional
        Tuning and thresholds; default the model's shipped configuration.
    library : path, optional
        An already-built library (workers pass the path they were handed).

    Examples
    --------
    >>> bank = Bank("eha")                                     # doctest: +SKIP
    >>> run = bank.run(u, y)          # u (n, 1) coil current [A], y (n, 2) x [m], pm [Pa]
    >>> run.x[-1, 0]                  # E1's final (x, v, Pm, Ksd, beta) in SI
    """

    def __init__(self, model: str = "eha", config=None, library=None):
        self.cdll, self.manifest, self.library_path = load_library(model, library)
        self.model = model
        self.config = config if isinstance(config, BankConfig) else load_config(self.manifest, config)
        m = self.manifest
        self.dims = m["dims"]
        self.layout = m["state_layout"]
        self.names = [e["name"] for e in m["bank"]]
        self.state_names = [s["name"] for s in m["states"]]
        self.measurement_names = [s["name"] for s in m["measurements"]]
        self.input_names = [s["name"] for s in m["inputs"]]
        self.scale = np.array([s["scale"] for s in m["states"]])
        self.p = np.array([c["value"] for c in m["constants"]], dtype=float)
        self.T = m["T"]
        self._run = bind(self.cdll, m["functions"]["bank_run"])

    def constants(self, **overrides) -> np.ndarray:
        """The constant vector with some entries replaced (SI), e.g. ``constants(Vo=8e-4)``."""
        p = self.p.copy()
        names = [c["name"] for c in self.manifest["constants"]]
        for k, v in overrides.items():
            p[names.index(k)] = v
        return p

    def initial_state(self, z0=None, P0=None, w0=None) -> np.ndarray:
        """A fresh carried-state buffer (n_est, state_length) from the configuration."""
        d, lay = self.dims, self.layout
        st = np.zeros((d["n_est"], lay["length"]))
        st[:, lay["z"]:lay["z"] + d["n_x"]] = self.config.z0 if z0 is None else z0
        P0 = self.config.p0 if P0 is None else np.broadcast_to(P0, self.config.p0.shape)
        st[:, lay["P"]:lay["P"] + d["n_x"] ** 2] = P0.reshape(d["n_est"], -1)
        if d["n_w"] and w0 is not None:
            st[:, lay["w"]:lay["w"] + d["n_w"]] = w0
        return st

    def run(self, u, y, *, state=None, decimate: int = 1, keep_P: bool = True,
            estimators=None, p=None) -> BankRun:
        """Run the bank over ``n`` samples.

        Parameters
        ----------
        u : (n, n_u) array_like
            Inputs in SI (for the EHA the measured coil current, A).
        y : (n, n_y) array_like
            Measurements in SI; NaN marks a missing sample.
        state : (n_est, L) ndarray, optional
            Carried state from a previous chunk (it is updated in place); default a fresh one.
        decimate : int
            Keep every ``decimate``-th sample of the histories (global index).
        keep_P : bool
            Return covariance histories.
        estimators : sequence of str, optional
            Run only these (others return NaN).
        p : (n_p,) array_like, optional
            Constants in SI (default the manifest's values).
        """
        d = self.dims
        u = np.ascontiguousarray(u, dtype=float).reshape(-1, d["n_u"])
        y = np.ascontiguousarray(y, dtype=float).reshape(-1, d["n_y"])
        if u.shape[0] != y.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples and y {y.shape[0]}; they must match")
        n = u.shape[0]
        st = self.initial_state() if state is None else state
        if st.shape != (d["n_est"], self.layout["length"]) or not st.flags.c_contiguous:
            raise ValueError("state: expected a C-contiguous buffer from Bank.initial_state()")
        if decimate < 1:
            raise ValueError(f"decimate: expected an integer >= 1, got {decimate!r}")
        active = 0
        for e, name in enumerate(self.names):
            if estimators is None or name in estimators:
                active |= 1 << e
        k0 = int(st[0, self.layout["k"]])
        first = (-k0) % decimate
        n_out = 0 if first >= n else (n - 1 - first) // decimate + 1
        z = np.empty((n_out, d["n_est"], d["n_x"]))
        P = np.empty((n_out, d["n_est"], d["n_x"], d["n_x"])) if keep_P else None
        nu = np.empty((n_out, d["n_est"], d["n_y"]))
        nis = np.empty((n_out, d["n_est"]))
        pv = np.ascontiguousarray(self.p if p is None else p, dtype=float)
        c = self.config
        got = self._run(n, c_ptr(u), c_ptr(y), c_ptr(pv), c_ptr(np.ascontiguousarray(c.q)),
                        c_ptr(np.ascontiguousarray(c.r)), c_ptr(c.lo), c_ptr(c.hi), active,
                        c_ptr(st), decimate, c_ptr(z), c_ptr(P), c_ptr(nu), c_ptr(nis))
        if got != n_out:
            raise RuntimeError(f"internal: bank stored {got} samples, expected {n_out}")
        lay = self.layout
        status = st[:, lay["status"]].astype(int)
        with np.errstate(over="ignore", invalid="ignore"):   # a diverged estimate may be huge
            x = z * self.scale
        return BankRun(
            k=k0 + first + decimate * np.arange(n_out),
            z=z, x=x, P=P, nu=nu, nis=nis, status=status,
            diverged_k=np.where(status != 0, st[:, lay["diverged_k"]], -1).astype(np.int64),
            missing=st[:, lay["missing"]:lay["missing"] + d["n_y"]].astype(np.int64),
            missing_inputs=st[:, lay["missing_u"]:lay["missing_u"] + d["n_u"]].astype(np.int64),
            state=st)
