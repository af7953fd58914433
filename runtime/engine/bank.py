"""Running the compiled EKF bank (or any of its estimators) on arrays of inputs and measurements.

One call of the generated ``<model>_bank_run`` processes a whole chunk of samples in C; this
module only prepares arrays, carries the filter state between chunks, and converts the scaled
estimates back to SI using the manifest's scales.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdd.contract import samples

from ..io.config import BankConfig, load_config
from ..contract.loader import bind, c_ptr, load_library, truth_ref
from ..errors import shown
from ehafdd.contract import FLOAT_SUFFIX


@dataclass(frozen=True)
class BankRun:
    """Histories of one run; time first.  ``k`` are the global sample indices stored.

    ``z`` (n_t, n_est, n_x) scaled estimates; ``x`` the same in SI; ``P`` (n_t, n_est, n_x, n_x)
    scaled covariance or None; ``nu`` (n_t, n_est, n_y) scaled innovations (NaN where the
    estimator does not use a measurement or it was missing; None unless kept); ``nis`` (n_t, n_est) normalised
    innovation squared; ``status`` (n_est,) divergence bits; ``diverged_k`` (n_est,) sample index
    of divergence or -1; ``missing`` (n_est, n_y) counts of skipped measurement updates;
    ``missing_inputs`` (n_est, n_u) counts of input samples replaced by the previous one;
    ``recoveries`` (n_est,) how often each estimator re-initialised after a divergence, and
    ``recovered_k`` (n_est,) the global sample index of its last re-initialisation or -1 (both
    as the state holds them at the end of the run: over every chunk of a carried state).
    A stored row of ``z`` is NaN while its estimator is diverged; the first finite row after
    NaN rows is its rejoin (the re-initialisation's sample), and its flags stay down for the
    residuals' warm-up after it (``Bank.recovery_settings``).
    """

    k: np.ndarray
    z: np.ndarray
    x: np.ndarray
    P: np.ndarray | None
    nu: np.ndarray | None
    nis: np.ndarray
    status: np.ndarray
    diverged_k: np.ndarray
    missing: np.ndarray
    missing_inputs: np.ndarray
    state: np.ndarray
    flags: np.ndarray | None = None   # (n_t, n_est, n_par) bool, when run with ``flags=``
    # (n_t, n_est, n_par) bool, with ``flags=``: the filter knows the parameter to better than
    # ``informed_fraction`` of its threshold (the flag may be reassessed without excitation)
    informed: np.ndarray | None = None
    recoveries: np.ndarray | None = None   # (n_est,) int64; None: a bank generated without recovery
    recovered_k: np.ndarray | None = None  # (n_est,) int64, -1: never


def recovery_settings(residuals, T: float) -> dict:
    """The recovery in samples: ``recover_n`` clean samples before a diverged estimator
    re-initialises (``round(recover_s / T)``, at least 1 for a positive ``recover_s``; 0:
    never) and ``rejoin_warmup_n`` samples after it during which its flags stay down
    (``round(warmup_s / T)``, the start-up warm-up).  The runtime's bank and the exported FDD
    fill their states with these."""
    return {"recover_n": samples(residuals.recover_s, T, 1) if residuals.recover_s > 0 else 0,
            "rejoin_warmup_n": samples(residuals.warmup_s, T)}


def precision_model(model: str, precision: str = "double") -> str:
    """The generated model folder of ``model`` in ``precision`` (``float``: ``<model>_f32``)."""
    if precision not in ("double", "float"):
        raise ValueError(f"precision: expected double or float; got {precision!r}")
    if precision == "float" and not model.endswith(FLOAT_SUFFIX):
        return model + FLOAT_SUFFIX
    return model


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
    >>> import numpy as np
    >>> bank = Bank("eha")
    >>> u, y = np.zeros((100, 1)), np.zeros((100, 2))   # coil current [A]; x [m], pm [Pa]
    >>> run = bank.run(u, y)
    >>> run.x.shape                                       # (n_t, n_est, n_x), SI
    (100, 3, 5)
    >>> bank.state_names
    ['x', 'v', 'Pm', 'Ksd', 'beta']

    Notes
    -----
    A single-precision build (``generated/<model>_f32``, manifest ``"precision": "float32"``) is
    loaded the same way: its arrays are passed as float32 (``dtype``), the carried state is
    float32, the histories come back converted (exactly) to float64, and its configuration is
    that of the model it is a variant of (``variant_of``).
    """

    def __init__(self, model: str = "eha", config=None, library=None):
        self.cdll, self.manifest, self.library_path = load_library(model, library)
        self.model = model
        m = self.manifest
        self.precision = m.get("precision", "float64")
        self.dtype = np.float32 if self.precision == "float32" else np.float64
        self.counter_limit = m.get("counter_exact_to")
        # a float build is tuned like the model it is a variant of
        cm = dict(m, model=m.tuning_model) if m.tuning_model != m.model else m
        self.config = config if isinstance(config, BankConfig) else load_config(cm, config)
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
        self._run_flags = bind(self.cdll, m["functions"]["bank_run_flags"])
        self.parameter_names = m.parameter_names
        self.flag_ref = np.array([p.flag_ref for p in m.parameters])

    @property
    def truth_ref(self):
        """The truth model this bank's fault studies simulate: its folder or its name
        (:func:`runtime.contract.loader.truth_ref`)."""
        return truth_ref(self.model, self.manifest)

    def cached(self, key, make):
        """A value derived from the configuration, made (``make()``) once per configuration
        object: a new ``config`` starts a new cache, so no value outlives what it derives from.
        Arrays in it are read-only; callers copy before changing them."""
        cache = self.__dict__.get("_cache")
        if cache is None or cache[0] is not self.config:
            cache = self._cache = (self.config, {})
        try:
            return cache[1][key]
        except KeyError:
            value = cache[1][key] = make()
            return value

    def constants(self, **overrides) -> np.ndarray:
        """The constant vector with some entries replaced (SI), e.g. ``constants(Vo=8e-4)``."""
        p = self.p.copy()
        names = [c["name"] for c in self.manifest["constants"]]
        for k, v in overrides.items():
            p[names.index(k)] = v
        return p

    def recovery_settings(self) -> dict:
        """:func:`recovery_settings` of this bank's configuration."""
        return recovery_settings(self.config.residuals, self.T)

    def initial_state(self, z0=None, P0=None, w0=None) -> np.ndarray:
        """A fresh carried-state buffer (n_est, state_length) from the configuration.

        ``z0`` (scaled, (n_x,) or (n_est, n_x)) and ``P0`` (scaled, (n_est, n_x, n_x) or what
        broadcasts to it) default to the configuration's; the buffer also keeps them as what a
        diverged estimator restarts from, with :meth:`recovery_settings`."""
        d, lay = self.dims, self.layout
        st = np.zeros((d["n_est"], lay["length"]), dtype=self.dtype)
        st[:, lay["z"]:lay["z"] + d["n_x"]] = self.config.z0 if z0 is None else z0
        P0 = self.config.p0 if P0 is None else np.broadcast_to(P0, self.config.p0.shape)
        st[:, lay["P"]:lay["P"] + d["n_x"] ** 2] = P0.reshape(d["n_est"], -1)
        if d["n_w"] and w0 is not None:
            st[:, lay["w"]:lay["w"] + d["n_w"]] = w0
        if "z0" in lay:                   # a bank generated with recovery
            st[:, lay["z0"]:lay["z0"] + d["n_x"]] = st[:, lay["z"]:lay["z"] + d["n_x"]]
            st[:, lay["P0"]:lay["P0"] + d["n_x"] ** 2] = st[:, lay["P"]:lay["P"] + d["n_x"] ** 2]
            rs = self.recovery_settings()
            st[:, lay["recover_n"]] = rs["recover_n"]
            st[:, lay["rejoin_warmup_n"]] = rs["rejoin_warmup_n"]
        if "informed_frac2" in lay:
            st[:, lay["informed_frac2"]] = self.config.residuals.informed_fraction ** 2
            st[:, lay["recovered_k"]] = -1
        return st

    def threshold_matrix(self) -> np.ndarray:
        """(n_params, n_est) thresholds of the configuration (``inf``: that flag is off;
        read-only)."""
        def make():
            m = self.config.residuals.threshold_matrix(self.parameter_names, self.names)
            m.setflags(write=False)
            return m
        return self.cached("threshold_matrix", make)

    def dmatrix(self):
        """The manifest's D-matrix restricted to the flags this configuration raises
        (:func:`runtime.fdi.diagnosis.restrict`; the manifest's own where every flag is on)."""
        from ..fdi.diagnosis import dmatrix_from_manifest, quiet, restrict
        rc = self.config.residuals
        return self.cached("dmatrix", lambda: restrict(
            quiet(dmatrix_from_manifest(self.manifest),
                  rc.quiet_mask(self.parameter_names, self.names)),
            np.isfinite(self.threshold_matrix()).reshape(-1)))

    def extended_dmatrix(self):
        """:meth:`dmatrix` with one NIS column per estimator (the campaign tests')."""
        from ..fdi.diagnosis import extended_dmatrix
        rc = self.config.residuals
        return self.cached("extended_dmatrix", lambda: extended_dmatrix(
            self.manifest, np.isfinite(self.threshold_matrix()).reshape(-1),
            rc.quiet_mask(self.parameter_names, self.names)))

    def flag_settings(self) -> dict | None:
        """The configuration's flag evaluation in samples, for ``run(..., flags=...)``:
        ``thresholds`` (n_est, n_params), one per estimator and parameter (``inf``: that flag is
        off), ``n_on``, ``n_off`` and ``warmup``."""
        def make():
            rc = self.config.residuals
            thr = np.ascontiguousarray(self.threshold_matrix().T)
            thr.setflags(write=False)
            return {"thresholds": thr, "n_on": samples(rc.persistence_s, self.T, 1),
                    "n_off": samples(rc.clear_s, self.T, 1),
                    "warmup": samples(rc.warmup_s, self.T)}
        fs = self.cached("flag_settings", make)
        return None if fs is None else dict(fs)

    def run(self, u, y, *, state=None, decimate: int = 1, keep_P: bool = True,
            estimators=None, p=None, flags: dict | None = None, keep_nu: bool = True) -> BankRun:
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
        keep_nu : bool
            Return innovation histories (``BankRun.nu`` is None without).
        estimators : sequence of str, optional
            Run only these (others return NaN).
        p : (n_p,) array_like, optional
            Constants in SI (default the manifest's values).
        flags : dict, optional
            Evaluate the parameter flags in the compiled loop at every sample
            (:meth:`flag_settings`: ``thresholds`` on ``|theta / nominal - 1|``, (n_est,
            n_params) or one per parameter (n_params,) for every estimator, ``n_on``,
            ``n_off`` and ``warmup`` in samples); returned as ``BankRun.flags``.
        """
        d = self.dims
        u = np.ascontiguousarray(u, dtype=self.dtype).reshape(-1, d["n_u"])
        y = np.ascontiguousarray(y, dtype=self.dtype).reshape(-1, d["n_y"])
        if u.shape[0] != y.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples and y {y.shape[0]}; they must match")
        n = u.shape[0]
        st = self.initial_state() if state is None else state
        if (st.shape != (d["n_est"], self.layout["length"]) or not st.flags.c_contiguous
                or st.dtype != self.dtype):
            raise ValueError("state: expected a C-contiguous buffer from Bank.initial_state()")
        if decimate < 1:
            raise ValueError(f"decimate: expected an integer >= 1, got {shown(decimate)}")
        unknown = sorted(set(estimators or ()) - set(self.names))
        if unknown:
            raise ValueError(f"estimators: {', '.join(unknown)} not in the bank of {self.model}; "
                             f"expected some of {', '.join(self.names)}")
        if p is not None and np.shape(p) != self.p.shape:
            raise ValueError(f"p: expected {self.p.size} constants (manifest order), got "
                             f"shape {np.shape(p)}; use Bank.constants(name=value)")
        active = 0
        for e, name in enumerate(self.names):
            if estimators is None or name in estimators:
                active |= 1 << e
        k0 = int(st[0, self.layout["k"]])
        if self.counter_limit and k0 + n > self.counter_limit:
            raise ValueError(f"{self.model}: the {self.precision} sample counter is exact only up "
                             f"to {self.counter_limit} samples; got {k0 + n}: split the run or "
                             "reset the state")
        first = (-k0) % decimate
        n_out = 0 if first >= n else (n - 1 - first) // decimate + 1
        real = self.dtype
        z = np.empty((n_out, d["n_est"], d["n_x"]), dtype=real)
        P = np.empty((n_out, d["n_est"], d["n_x"], d["n_x"]), dtype=real) if keep_P else None
        nu = np.empty((n_out, d["n_est"], d["n_y"]), dtype=real) if keep_nu else None
        nis = np.empty((n_out, d["n_est"]), dtype=real)
        pv = np.ascontiguousarray(self.p if p is None else p, dtype=real)
        c = self.config
        big = np.finfo(real).max          # the unbounded states' +-1e300 as the build's largest
        lo, hi = (np.ascontiguousarray(np.clip(b, -big, big), dtype=real) for b in (c.lo, c.hi))
        # every array whose address goes to C is held by a name until the call returns (a
        # temporary's pointer would dangle: in a float build q and r are converted copies)
        qv = np.ascontiguousarray(c.q, dtype=real)
        rv = np.ascontiguousarray(c.r, dtype=real)
        common = (n, c_ptr(u), c_ptr(y), c_ptr(pv), c_ptr(qv), c_ptr(rv), c_ptr(lo), c_ptr(hi),
                  active,
                  c_ptr(st), decimate, c_ptr(z), c_ptr(P), c_ptr(nu), c_ptr(nis))
        fl = None
        if flags is None:
            got = self._run(*common)
        else:
            fl = np.zeros((n_out, d["n_est"], len(self.parameter_names)), dtype=np.uint8)
            ref = np.ascontiguousarray(self.flag_ref, dtype=real)
            thr = np.ascontiguousarray(np.broadcast_to(
                np.asarray(flags["thresholds"], dtype=real),
                (d["n_est"], len(self.parameter_names))))
            got = self._run_flags(*common, c_ptr(ref), c_ptr(thr), int(flags["n_on"]),
                                  int(flags["n_off"]), float(flags["warmup"]), c_ptr(fl))
        if got != n_out:
            raise RuntimeError(f"internal: bank stored {got} samples, expected {n_out}")
        if real is not np.float64:        # histories in float64 for the numerics downstream
            z, nis = z.astype(float), nis.astype(float)
            nu = nu.astype(float) if nu is not None else None
            P = P.astype(float) if P is not None else None
        lay = self.layout
        status = st[:, lay["status"]].astype(int)
        recoveries = recovered_k = None
        if "recoveries" in lay:
            recoveries = st[:, lay["recoveries"]].astype(np.int64)
            recovered_k = np.where(recoveries > 0, st[:, lay["recovered_k"]], -1).astype(np.int64)
        with np.errstate(over="ignore", invalid="ignore"):   # a diverged estimate may be huge
            x = z * self.scale
        return BankRun(
            k=k0 + first + decimate * np.arange(n_out),
            z=z, x=x, P=P, nu=nu, nis=nis, status=status,
            diverged_k=np.where(status != 0, st[:, lay["diverged_k"]], -1).astype(np.int64),
            missing=st[:, lay["missing"]:lay["missing"] + d["n_y"]].astype(np.int64),
            missing_inputs=st[:, lay["missing_u"]:lay["missing_u"] + d["n_u"]].astype(np.int64),
            state=st, flags=None if fl is None else (fl & 1).view(bool),
            informed=None if fl is None else ((fl & 2) != 0),
            recoveries=recoveries, recovered_k=recovered_k)
