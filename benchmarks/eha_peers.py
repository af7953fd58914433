"""Hand-written peers of the generated EHA bank: one reference for the benchmark and the tests.

Benchmark and test code, not product code (the runtime names no model's quantities): the scaled
``eha`` estimator model and its Jacobian written out by hand from the equations (constants read by
name from the manifest), a plain numpy EKF (:func:`reference_run`), filterpy's
``ExtendedKalmanFilter`` on the same model (:class:`FilterpyEha`), and the hand-written C bank of
``floor_eha.c`` (:class:`FloorBank`).  ``tests/codegen/test_reference_ekf.py`` checks the generated
bank against the first two to 1e-9; ``ehafdd bench`` times all of them against it.  Loaded by path
(``runtime.bench.peers.load_peers``), so a source checkout needs no install for it.

Semantics of one estimator (as the generated ``<m>_bank_run``): sample 0 only initialises; sample
``k >= 1`` predicts from ``k - 1`` with the input of sample ``k - 1`` (through the valve-lag input
state ``i_v``), ``F`` at the previous estimate, ``P- = F P F' + diag(q)``, then updates with the
measurements of ``y[k]`` the estimator uses that are not NaN: ``H`` at the predicted state, Joseph
form, ``z`` clipped to ``[lo, hi]``, ``P`` symmetrised.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from pathlib import Path

import numpy as np

MEASUREMENTS = ("x", "pm")
STATE_NAMES = ("x", "v", "Pm", "Ksd", "beta")
BANK = {"E1": ("x", "pm"), "E2": ("x",), "E3": ("pm",)}

# the floor's constants, in the order of its C enum (filled by name from the manifest)
FLOOR_CONSTANTS = ("lT", "m", "A", "Vo", "beq", "C1g", "C2g", "Ps", "wv", "Fc", "v_coulomb")
FLOOR_LAYOUT = {"z": 0, "P": 5, "length": 25}      # P: packed upper triangle (15)
# what floor_eha.c was written for; checked against the manifest before it is used
FLOOR_MODEL = {"states": list(STATE_NAMES), "input_states": ["i_v"], "inputs": ["i_c"],
               "measurements": list(MEASUREMENTS),
               "bank": {k: list(v) for k, v in BANK.items()}}
HERE = Path(__file__).resolve().parent


class EhaModel:
    """The scaled ``eha`` estimator model, written out by hand.

    State ``z = [x / 1e-3, v / 0.1, Pm / 1e6, Ksd / Ksd_nom, beta / beta_nom]``; input state ``i_v``
    (spool position as current) with ``i_v+ = i_v + T wv (i_c - i_v)``; forward Euler of::

        x'  = v
        v'  = (-Ksd x / lT^2 - beq v - Fc v / sqrt(v^2 + v_coulomb^2) + A Pm) / m
        Pm' = (4 beta / Vo) c(x) (C1g i_v g(Pm) - A v - C2g Pm)
        g   = sqrt(max(1 - sign(i_v) Pm / Ps, 1e-6))         (square-root orifice)
        c   = 1 / max(1 - (2 A x / Vo)^2, 0.05)               (two-chamber stiffening)

    and ``h(z) = [x / 1e-3, Pm / 1e6]``.
    """

    def __init__(self, constants: dict[str, float], T: float):
        self.c = dict(constants)
        self.T = T
        self.S = np.array([1e-3, 0.1, 1e6, self.c["Ksd_nom"], self.c["beta_nom"]])
        self.My = np.array([1e-3, 1e6])
        self.H_full = np.array([[1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0]])

    def _parts(self, z, i_v):
        c = self.c
        x, v, Pm, Ksd, beta = self.S * z
        a = 1.0 - np.sign(i_v) * Pm / c["Ps"]
        g = np.sqrt(max(a, 1e-6))
        eps = 2 * c["A"] * x / c["Vo"]
        stiff = 1.0 / max(1.0 - eps**2, 0.05)   # floored past the stroke (never reached here)
        flow = c["C1g"] * i_v * g - c["A"] * v - c["C2g"] * Pm
        return x, v, Pm, Ksd, beta, a, g, eps, stiff, flow

    def f(self, z, i_v):
        c = self.c
        x, v, Pm, Ksd, beta, a, g, eps, stiff, flow = self._parts(z, i_v)
        xdot = np.array([v,
                         (-Ksd / c["lT"] ** 2 * x - c["beq"] * v - self._coulomb(v)
                          + c["A"] * Pm) / c["m"],
                         4 * beta / c["Vo"] * stiff * flow,
                         0.0, 0.0])
        return z + self.T * xdot / self.S

    def F(self, z, i_v):
        """df/dz: I + T S^-1 J S with J the physical Jacobian, derived by hand."""
        c = self.c
        x, v, Pm, Ksd, beta, a, g, eps, stiff, flow = self._parts(z, i_v)
        k = 4 * beta / c["Vo"]
        dg = -np.sign(i_v) / (2 * c["Ps"] * g) if a > 1e-6 else 0.0
        dstiff = (stiff**2 * 2 * eps * 2 * c["A"] / c["Vo"]) if 1.0 - eps**2 >= 0.05 else 0.0
        lm = c["lT"] ** 2 * c["m"]
        J = np.zeros((5, 5))
        J[0, 1] = 1.0
        J[1, 0] = -Ksd / lm
        J[1, 1] = -(c["beq"] + self._dcoulomb(v)) / c["m"]
        J[1, 2] = c["A"] / c["m"]
        J[1, 3] = -x / lm
        J[2, 0] = k * dstiff * flow
        J[2, 1] = -k * stiff * c["A"]
        J[2, 2] = k * stiff * (c["C1g"] * i_v * dg - c["C2g"])
        J[2, 4] = 4 / c["Vo"] * stiff * flow
        return np.eye(5) + self.T * J * self.S[None, :] / self.S[:, None]

    def _coulomb(self, v):
        """Coulomb friction force Fc v / sqrt(v^2 + v_coulomb^2) (0 at the nominal Fc = 0)."""
        return self.c["Fc"] * v / np.sqrt(v**2 + self.c["v_coulomb"] ** 2)

    def _dcoulomb(self, v):
        vc2 = self.c["v_coulomb"] ** 2
        return self.c["Fc"] * vc2 / (v**2 + vc2) ** 1.5

    def valve(self, i_v, i_c):
        return i_v + self.T * self.c["wv"] * (i_c - i_v)

    @classmethod
    def from_manifest(cls, manifest: dict) -> "EhaModel":
        return cls({c["name"]: c["value"] for c in manifest["constants"]}, manifest["T"])


def reference_run(model: EhaModel, cfg, e: int, uses: tuple[str, ...], u, y):
    """The numpy EKF of estimator ``e`` (its measurements ``uses``) over ``u (n, 1)``, ``y (n, 2)``.

    Returns z (n, 5), P (n, 5, 5), nu (n, 2) scaled innovations (NaN where not used or missing),
    nis (n,) (NaN at sample 0, 0 for a prediction-only sample).
    """
    n = len(u)
    rows_all = [MEASUREMENTS.index(m) for m in uses]
    q, r = cfg.q[e], cfg.r[e]
    z, P, i_v = cfg.z0[e].copy(), cfg.p0[e].copy(), 0.0
    Z, PP = np.empty((n, 5)), np.empty((n, 5, 5))
    NU, NIS = np.full((n, 2), np.nan), np.full(n, np.nan)
    Z[0], PP[0] = z, P
    for k in range(1, n):
        F = model.F(z, i_v)
        z_pred = model.f(z, i_v)
        i_v = model.valve(i_v, u[k - 1, 0])
        P_pred = F @ P @ F.T + np.diag(q)
        rows = [i for i in rows_all if np.isfinite(y[k, i])]
        if rows:
            H = model.H_full[rows]
            nu = y[k, rows] / model.My[rows] - H @ z_pred
            R = np.diag(r[rows])
            S = H @ P_pred @ H.T + R
            K = np.linalg.solve(S, H @ P_pred).T
            z = z_pred + K @ nu
            IKH = np.eye(5) - K @ H
            P = IKH @ P_pred @ IKH.T + K @ R @ K.T
            NU[k, rows] = nu
            NIS[k] = nu @ np.linalg.solve(S, nu)
        else:
            z, P = z_pred, P_pred
            NIS[k] = 0.0
        z = np.clip(z, cfg.lo, cfg.hi)
        P = 0.5 * (P + P.T)
        Z[k], PP[k] = z, P
    return Z, PP, NU, NIS


def numpy_ekf(model: EhaModel, cfg, e: int, rows: list[int], u, y):
    """:func:`reference_run` of estimator ``e`` using measurement indices ``rows``: ``(z, P)``."""
    z, P, _, _ = reference_run(model, cfg, e, tuple(MEASUREMENTS[i] for i in rows), u, y)
    return z, P


class FilterpyEha:
    """filterpy's ExtendedKalmanFilter with the nonlinear f and the valve-lag input state.

    ``F`` is set at the previous estimate before ``predict`` (which calls the overridden
    ``predict_x``); ``update`` takes H at the predicted state.  (``predict_update`` would take H
    before the prediction: a known filterpy bug, not used.)
    """

    def __init__(self, model: EhaModel, cfg, e: int, rows: list[int] | None = None):
        from filterpy.kalman import ExtendedKalmanFilter

        model_ = model

        class _EKF(ExtendedKalmanFilter):
            i_v = 0.0

            def predict_x(self, u=0):
                self.x = model_.f(self.x.ravel(), self.i_v).reshape(-1, 1)
                self.i_v = model_.valve(self.i_v, u)

        self.model = model
        self.rows = list(range(len(MEASUREMENTS))) if rows is None else list(rows)
        self.ekf = _EKF(dim_x=5, dim_z=len(self.rows))
        self.ekf.x = cfg.z0[e].reshape(-1, 1).copy()
        self.ekf.P = cfg.p0[e].copy()
        self.ekf.Q = np.diag(cfg.q[e])
        self.R = np.diag(cfg.r[e][self.rows])

    def run(self, u, y):
        ekf, H, rows = self.ekf, self.model.H_full[self.rows], self.rows
        My = self.model.My[rows]
        n = len(u)
        Z, PP = np.empty((n, 5)), np.empty((n, 5, 5))
        Z[0], PP[0] = ekf.x.ravel(), ekf.P
        for k in range(1, n):
            ekf.F = self.model.F(ekf.x.ravel(), ekf.i_v)
            ekf.predict(u=u[k - 1, 0])
            ekf.update((y[k, rows] / My).reshape(-1, 1), HJacobian=lambda x: H,
                       Hx=lambda x: H @ x, R=self.R)
            Z[k], PP[k] = ekf.x.ravel(), ekf.P
        return Z, PP


def filterpy_ekf(model: EhaModel, cfg, e: int, rows: list[int], u, y):
    """:class:`FilterpyEha` of estimator ``e`` using measurement indices ``rows``: ``(z, P)``."""
    return FilterpyEha(model, cfg, e, rows).run(u, y)


# -- the hand-written C floor ---------------------------------------------------------------------

def _floor_mismatch(manifest: dict) -> str | None:
    got = {"states": [s["name"] for s in manifest["states"]],
           "input_states": [s["name"] for s in manifest["input_states"]],
           "inputs": [s["name"] for s in manifest["inputs"]],
           "measurements": [s["name"] for s in manifest["measurements"]],
           "bank": {e["name"]: list(e["measurements"]) for e in manifest["bank"]}}
    for key, want in FLOOR_MODEL.items():
        if got[key] != want:
            return f"floor_eha.c is written for {key} = {want}; the manifest has {got[key]}"
    names = {c["name"] for c in manifest["constants"]}
    missing = [c for c in FLOOR_CONSTANTS if c not in names]
    if missing or manifest.get("discretisation") != "euler":
        return (f"floor_eha.c needs Euler and the constants {', '.join(FLOOR_CONSTANTS)}; "
                f"missing {missing}, discretisation {manifest.get('discretisation')!r}")
    return None


class FloorBank:
    """The hand-written C bank of ``benchmarks/floor_eha.c``, with the generated bank's inputs.

    Raises ``FileNotFoundError`` when the source is not there (an installed package without the
    source checkout) and ``ValueError`` when the model is not the one it was written for.
    """

    def __init__(self, bank, build_library, c_ptr):
        src = HERE / "floor_eha.c"
        if not src.is_file():
            raise FileNotFoundError(f"{src} not found: the floor is benchmark code of a source "
                                    "checkout (set EHAFDD_BENCHMARKS_DIR to its benchmarks/)")
        bad = _floor_mismatch(bank.manifest)
        if bad:
            raise ValueError(bad)
        with tempfile.TemporaryDirectory(prefix="ehafdd-floor-") as tmp:
            # a folder of its own, so that only floor_eha.c enters the build key
            shutil.copy2(src, Path(tmp) / src.name)
            self.library_path = build_library("floor_eha", Path(tmp), [src.name])
        self._c_ptr = c_ptr
        self.cdll = ctypes.CDLL(str(self.library_path))
        if self.cdll.floor_eha_state_length() != FLOOR_LAYOUT["length"]:
            raise ValueError("floor_eha.c and eha_peers.py disagree on the state layout")
        self._run = self.cdll.floor_eha_run
        self._run.restype = ctypes.c_int
        vp, ci = ctypes.c_void_p, ctypes.c_int
        self._run.argtypes = [ci, vp, vp, vp, vp, ctypes.c_double, vp, vp, vp, vp, ci, vp, ci,
                              vp, vp, vp]
        m = bank.manifest
        value = {c["name"]: c["value"] for c in m["constants"]}
        self.constants = np.array([value[c] for c in FLOOR_CONSTANTS])
        self.scales = np.array([s["scale"] for s in m["states"]]
                               + [s["scale"] for s in m["measurements"]])
        self.T = float(m["T"])
        self.config = bank.config
        self.names = list(bank.names)
        iu = np.triu_indices(5)
        self._iu = iu

    def initial_state(self) -> np.ndarray:
        c = self.config
        st = np.zeros((len(self.names), FLOOR_LAYOUT["length"]))
        st[:, :5] = c.z0
        st[:, 5:20] = c.p0[:, self._iu[0], self._iu[1]]
        return st

    def active(self, estimators=None) -> int:
        return sum(1 << e for e, name in enumerate(self.names)
                   if estimators is None or name in estimators)

    def run(self, u, y, state=None, decimate: int = 0, keep_P: bool = False, active: int = 7):
        """Run over ``n`` samples; return ``(z (n_out, 3, 5), P or None, nis, state)``."""
        u = np.ascontiguousarray(u, dtype=float).reshape(-1)
        y = np.ascontiguousarray(y, dtype=float).reshape(-1, 2)
        n = len(u)
        st = self.initial_state() if state is None else state
        n_out = 0 if decimate <= 0 else (n - 1) // decimate + 1
        z = np.empty((n_out, 3, 5))
        P = np.empty((n_out, 3, 5, 5)) if keep_P else None
        nis = np.empty((n_out, 3))
        c = self.config
        c_ptr = self._c_ptr
        got = self._run(n, c_ptr(u), c_ptr(y), c_ptr(self.constants), c_ptr(self.scales), self.T,
                        c_ptr(np.ascontiguousarray(c.q)), c_ptr(np.ascontiguousarray(c.r)),
                        c_ptr(c.lo), c_ptr(c.hi), active, c_ptr(st), decimate, c_ptr(z),
                        c_ptr(P), c_ptr(nis))
        if got != n_out:
            raise RuntimeError(f"internal: floor stored {got} samples, expected {n_out}")
        return z, P, nis, st
