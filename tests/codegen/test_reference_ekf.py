"""The generated C EKF bank against EKFs written here by hand: a plain numpy EKF and filterpy's.

Neither reference uses modelgen: the scaled ``eha`` model, its Jacobian and the filter are written
out below from the equations (constants are read by name from the manifest, the runtime's side of
the contract).  The data is a noisy closed-loop run of the truth model (``eha_truth``).

Semantics of one estimator of the bank (runtime/bank.py, the generated ``<m>_bank_run``):

* sample 0 only initialises: the stored estimate is ``z0, P0``;
* sample ``k >= 1`` predicts from the estimate at ``k - 1`` with the input of sample ``k - 1``
  (through the valve-lag input state ``i_v``), ``F`` taken at the previous estimate,
  ``P- = F P F' + diag(q)``, then updates with the measurements of ``y[k]`` the estimator uses and
  that are not NaN: ``H`` at the predicted state, ``S = H P- H' + diag(r)``, ``K = P- H' S^-1``,
  Joseph form, ``z`` clipped to ``[lo, hi]``, ``P`` symmetrised.

Comparison (``assert_matches``): states by ``|z - z_ref| / max(|z_ref|, 1e-3)`` in the scaled
coordinates, where every state is O(1) by design (the floor is 1 um, 0.1 mm/s, 1 kPa and 0.1 % of
nominal Ksd and beta: below it the error is judged in absolute terms); covariances entry by entry
by ``|P_ij - P_ref_ij| / sqrt(P_ref_ii P_ref_jj)``, i.e. on the scale of the entry's standard
deviations, so that off-diagonal terms passing through zero are not divided by ~0.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from runtime.bank import Bank
from runtime.config import parse_config
from runtime.loader import load_manifest
from runtime.truth import Truth

pytestmark = pytest.mark.codegen

N = 10_000
COMMAND = (0.5, 0.5, 18.0)          # deg: offset, amplitude, rad/s
TOL = 1e-9
FLOOR_Z = 1e-3
STATE_NAMES = ("x", "v", "Pm", "Ksd", "beta")
MEASUREMENTS = ("x", "pm")
BANK = {"E1": ("x", "pm"), "E2": ("x",), "E3": ("pm",)}

TUNING = {
    "filter": {
        # lively enough that Ksd and beta move away from nominal within the 0.1 s of data
        "q_rate": {"x": 0.01, "v": 1.0, "Pm": 10.0, "Ksd": 1.0, "beta": 1.0},
        "p0_std": {"x": 0.1, "v": 0.1, "Pm": 0.5, "Ksd": 0.3, "beta": 0.3},
        "r_std": {"x": 20e-6, "pm": 0.05e6},
        "E3": {"r_std": {"pm": 0.1e6}, "p0_std": {"beta": 0.2}},
    },
}


# -- the hand-written model and filter -------------------------------------------------------------

class EhaModel:
    """The scaled ``eha`` estimator model, written out by hand.

    State ``z = [x / 1e-3, v / 0.1, Pm / 1e6, Ksd / Ksd_nom, beta / beta_nom]``; input state ``i_v``
    (spool position as current) with ``i_v+ = i_v + T wv (i_c - i_v)``; forward Euler of::

        x'  = v
        v'  = (-Ksd x / lT^2 - beq v + A Pm) / m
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
                         (-Ksd / c["lT"] ** 2 * x - c["beq"] * v + c["A"] * Pm) / c["m"],
                         4 * beta / c["Vo"] * stiff * flow,
                         0.0, 0.0])
        return z + self.T * xdot / self.S

    def F(self, z, i_v):
        """df/dz: I + T S^-1 J S with J the physical Jacobian, derived by hand."""
        c = self.c
        x, v, Pm, Ksd, beta, a, g, eps, stiff, flow = self._parts(z, i_v)
        k = 4 * beta / c["Vo"]
        dg = -np.sign(i_v) / (2 * c["Ps"] * g) if a > 1e-6 else 0.0
        dstiff = stiff**2 * 2 * eps * 2 * c["A"] / c["Vo"]
        lm = c["lT"] ** 2 * c["m"]
        J = np.zeros((5, 5))
        J[0, 1] = 1.0
        J[1, 0] = -Ksd / lm
        J[1, 1] = -c["beq"] / c["m"]
        J[1, 2] = c["A"] / c["m"]
        J[1, 3] = -x / lm
        J[2, 0] = k * dstiff * flow
        J[2, 1] = -k * stiff * c["A"]
        J[2, 2] = k * stiff * (c["C1g"] * i_v * dg - c["C2g"])
        J[2, 4] = 4 / c["Vo"] * stiff * flow
        return np.eye(5) + self.T * J * self.S[None, :] / self.S[:, None]

    def valve(self, i_v, i_c):
        return i_v + self.T * self.c["wv"] * (i_c - i_v)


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


def rel_state(z, z_ref) -> float:
    return float(np.max(np.abs(z - z_ref) / np.maximum(np.abs(z_ref), FLOOR_Z)))


def rel_cov(P, P_ref) -> float:
    d = np.sqrt(np.einsum("...ii->...i", P_ref))
    return float(np.max(np.abs(P - P_ref) / (d[..., :, None] * d[..., None, :])))


MEASURED: dict[str, float] = {}     # worst differences, printed in pytest's terminal summary


def assert_matches(label, z, P, z_ref, P_ref, nu=None, nu_ref=None, nis=None, nis_ref=None):
    errs = {"z": rel_state(z, z_ref), "P": rel_cov(P, P_ref)}
    if nu is not None:
        np.testing.assert_array_equal(np.isnan(nu), np.isnan(nu_ref))
        ok = ~np.isnan(nu_ref)
        errs["nu"] = float(np.max(np.abs(nu[ok] - nu_ref[ok]) / np.maximum(np.abs(nu_ref[ok]),
                                                                           FLOOR_Z)))
        np.testing.assert_array_equal(np.isnan(nis), np.isnan(nis_ref))
        ok = ~np.isnan(nis_ref)
        errs["nis"] = float(np.max(np.abs(nis[ok] - nis_ref[ok]) / np.maximum(nis_ref[ok],
                                                                              FLOOR_Z)))
    for key, err in errs.items():
        MEASURED[f"{label} {key}"] = err
        assert err <= TOL, f"{label}: {key} differs from the reference by {err:.3e} (> {TOL:g})"


# -- fixtures --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def manifest():
    return load_manifest("eha")


@pytest.fixture(scope="module")
def model(manifest):
    assert [s["name"] for s in manifest["states"]] == list(STATE_NAMES)
    assert [m["name"] for m in manifest["measurements"]] == list(MEASUREMENTS)
    assert {e["name"]: tuple(e["measurements"]) for e in manifest["bank"]} == BANK
    return EhaModel({c["name"]: c["value"] for c in manifest["constants"]}, manifest["T"])


@pytest.fixture(scope="module")
def data(needs_cc):
    """A noisy closed-loop truth run: u (n, 1) coil current, y (n, 2) x and pm, all SI."""
    truth = Truth("eha_truth")
    carry = truth.start(np.random.SeedSequence(1))
    rec, _ = truth.run(carry, N, COMMAND)
    cols = truth.columns
    u = rec[:, [cols.index("i_c")]]
    y = rec[:, [cols.index("x"), cols.index("pm")]]
    assert np.all(np.isfinite(rec)) and np.ptp(y[:, 0]) > 5e-3 and np.ptp(u) > 1e-3
    return u, y


@pytest.fixture(scope="module")
def cfg(manifest):
    return parse_config(TUNING, manifest, "test tuning")


@pytest.fixture(scope="module")
def bank(needs_cc, cfg):
    return Bank("eha", cfg)


@pytest.fixture(scope="module")
def full_run(bank, data):
    u, y = data
    return bank.run(u, y)


@pytest.fixture(scope="module")
def references(model, cfg, data):
    u, y = data
    return {name: reference_run(model, cfg, e, uses, u, y) for e, (name, uses) in
            enumerate(BANK.items())}


# -- tests -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("e, name", list(enumerate(BANK)))
def test_bank_matches_numpy_reference(full_run, references, model, cfg, e, name):
    z_ref, P_ref, nu_ref, nis_ref = references[name]
    run = full_run
    assert run.z.shape == (N, 3, 5) and run.P.shape == (N, 3, 5, 5)
    np.testing.assert_array_equal(run.k, np.arange(N))
    np.testing.assert_array_equal(run.status, 0)
    np.testing.assert_array_equal(run.missing, 0)
    # sample 0 is the initial estimate
    np.testing.assert_array_equal(run.z[0, e], cfg.z0[e])
    np.testing.assert_array_equal(run.P[0, e], cfg.p0[e])
    assert_matches(name, run.z[:, e], run.P[:, e], z_ref, P_ref, run.nu[:, e], nu_ref,
                   run.nis[:, e], nis_ref)
    # the comparison is not of two idle filters: the parameters were estimated, the covariance
    # moved far from P0 (and gained correlations), and the bounds never bound
    assert np.max(np.abs(z_ref[:, 3:] - 1.0)) > 5e-3
    assert np.max(np.abs(P_ref[-1] - cfg.p0[e])) > 1e-3
    assert np.max(np.abs(P_ref[-1] - np.diag(np.diag(P_ref[-1])))) > 1e-4
    assert np.all((z_ref > cfg.lo) & (z_ref < cfg.hi))
    np.testing.assert_allclose(run.x[:, e], run.z[:, e] * model.S, rtol=1e-15)


class FilterpyEha:
    """filterpy's ExtendedKalmanFilter with the nonlinear f and the valve-lag input state.

    ``F`` is set at the previous estimate before ``predict`` (which calls the overridden
    ``predict_x``); ``update`` takes H at the predicted state.  (``predict_update`` would take H
    before the prediction: a known filterpy bug, not used.)
    """

    def __init__(self, model: EhaModel, cfg, e: int):
        from filterpy.kalman import ExtendedKalmanFilter

        model_ = model

        class _EKF(ExtendedKalmanFilter):
            i_v = 0.0

            def predict_x(self, u=0):
                self.x = model_.f(self.x.ravel(), self.i_v).reshape(-1, 1)
                self.i_v = model_.valve(self.i_v, u)

        self.model = model
        self.ekf = _EKF(dim_x=5, dim_z=2)
        self.ekf.x = cfg.z0[e].reshape(-1, 1).copy()
        self.ekf.P = cfg.p0[e].copy()
        self.ekf.Q = np.diag(cfg.q[e])
        self.R = np.diag(cfg.r[e])

    def run(self, u, y):
        ekf, H = self.ekf, self.model.H_full
        n = len(u)
        Z, PP = np.empty((n, 5)), np.empty((n, 5, 5))
        Z[0], PP[0] = ekf.x.ravel(), ekf.P
        for k in range(1, n):
            ekf.F = self.model.F(ekf.x.ravel(), ekf.i_v)
            ekf.predict(u=u[k - 1, 0])
            ekf.update((y[k] / self.model.My).reshape(-1, 1), HJacobian=lambda x: H,
                       Hx=lambda x: H @ x, R=self.R)
            Z[k], PP[k] = ekf.x.ravel(), ekf.P
        return Z, PP


def test_bank_matches_filterpy_e1(full_run, model, cfg, data):
    pytest.importorskip("filterpy", reason="filterpy (the test extra) is not installed")
    u, y = data
    z_ref, P_ref = FilterpyEha(model, cfg, 0).run(u, y)
    assert_matches("E1 vs filterpy", full_run.z[:, 0], full_run.P[:, 0], z_ref, P_ref)


def test_missing_measurements_skip_their_update(bank, model, cfg, data, full_run):
    u, y = data
    y = y.copy()
    x_nan = np.zeros(N, bool)
    pm_nan = np.zeros(N, bool)
    pm_nan[2000:2500] = True            # a pressure drop-out: E3 predicts only, E1 uses x only
    x_nan[5000:5100] = True             # an LVDT drop-out: E2 predicts only
    x_nan[7000] = pm_nan[7000] = True   # both at once: every estimator predicts only
    pm_nan[8000:9000:97] = True         # scattered
    x_nan[8500:9500:89] = True
    y[x_nan, 0] = np.nan
    y[pm_nan, 1] = np.nan
    run = bank.run(u, y)
    n_x, n_pm = int(x_nan[1:].sum()), int(pm_nan[1:].sum())
    np.testing.assert_array_equal(run.missing, [[n_x, n_pm], [n_x, 0], [0, n_pm]])
    np.testing.assert_array_equal(run.status, 0)
    for e, (name, uses) in enumerate(BANK.items()):
        z_ref, P_ref, nu_ref, nis_ref = reference_run(model, cfg, e, uses, u, y)
        assert_matches(f"{name} with NaN", run.z[:, e], run.P[:, e], z_ref, P_ref, run.nu[:, e],
                       nu_ref, run.nis[:, e], nis_ref)
    # the drop-outs did change the estimates (the skipped path was taken)
    assert rel_state(run.z[:, 2], full_run.z[:, 2]) > 1e-6
    assert rel_state(run.z[:, 1], full_run.z[:, 1]) > 1e-6
    # prediction only: E3's Pm variance grows through the pressure drop-out, E2's x variance
    # through the LVDT one, and sample 7000 leaves every innovation NaN with nis 0
    assert np.all(np.diff(run.P[2000:2500, 2, 2, 2]) > 0)
    assert np.all(np.diff(run.P[5000:5100, 1, 0, 0]) > 0)
    assert np.all(np.isnan(run.nu[7000])) and np.all(run.nis[7000] == 0)


def test_clipping_at_a_binding_bound(needs_cc, manifest, model, cfg, data, references):
    """With beta's upper bound inside E1's trajectory, the estimate is clipped, P is not."""
    u, y = data
    hi = cfg.hi.copy()
    hi[4] = 1.0 + 0.5 * (references["E1"][0][:, 4].max() - 1.0)
    tight = replace(cfg, hi=hi)
    run = Bank("eha", tight).run(u, y, estimators=["E1"])
    z_ref, P_ref, _, _ = reference_run(model, tight, 0, BANK["E1"], u, y)
    assert np.sum(z_ref[:, 4] == hi[4]) > 10
    assert_matches("E1 clipped", run.z[:, 0], run.P[:, 0], z_ref, P_ref)
    assert np.all(np.isnan(run.z[:, 1:])) and np.all(np.isnan(run.P[:, 1:]))


def test_constants_are_arguments(bank, cfg, data, manifest, full_run):
    """Changing a constant at run time changes the bank exactly as it changes the reference."""
    u, y = data
    changes = {"Vo": 8.0e-4, "C1g": 0.11, "beq": 7.0e4}
    p = bank.constants(**changes)
    run = bank.run(u, y, p=p, estimators=["E2"])
    other = EhaModel({**{c["name"]: c["value"] for c in manifest["constants"]}, **changes},
                     manifest["T"])
    z_ref, P_ref, _, _ = reference_run(other, cfg, 1, BANK["E2"], u, y)
    assert_matches("E2 other constants", run.z[:, 1], run.P[:, 1], z_ref, P_ref)
    assert rel_state(run.z[:, 1], full_run.z[:, 1]) > 1e-3     # the constants did matter


def test_decimate_keeps_every_tenth_sample(bank, data, full_run):
    u, y = data
    run = bank.run(u, y, decimate=10)
    np.testing.assert_array_equal(run.k, np.arange(0, N, 10))
    for key in ("z", "x", "P", "nu", "nis"):
        np.testing.assert_array_equal(getattr(run, key), getattr(full_run, key)[::10], err_msg=key)
    np.testing.assert_array_equal(run.state, full_run.state)
    assert bank.run(u, y, decimate=10, keep_P=False).P is None


@pytest.mark.parametrize("decimate", [1, 10])
def test_two_chunks_equal_one_run(bank, data, full_run, decimate):
    u, y = data
    split = 3337                         # not a multiple of 10: the decimation phase carries over
    first = bank.run(u[:split], y[:split], decimate=decimate)
    second = bank.run(u[split:], y[split:], state=first.state, decimate=decimate)
    np.testing.assert_array_equal(np.concatenate([first.k, second.k]), np.arange(0, N, decimate))
    for key in ("z", "P", "nu", "nis"):
        joined = np.concatenate([getattr(first, key), getattr(second, key)])
        np.testing.assert_array_equal(joined, getattr(full_run, key)[::decimate], err_msg=key)
    np.testing.assert_array_equal(second.state, full_run.state)


def test_running_one_estimator_gives_its_part_of_the_bank(bank, data, full_run):
    u, y = data
    run = bank.run(u, y, estimators=["E2"])
    np.testing.assert_array_equal(run.z[:, 1], full_run.z[:, 1])
    np.testing.assert_array_equal(run.P[:, 1], full_run.P[:, 1])
    assert np.all(np.isnan(run.z[:, [0, 2]]))



def test_bad_api_arguments_name_the_field(bank):
    u, y = np.zeros((5, 1)), np.zeros((5, 2))
    with pytest.raises(ValueError, match="estimators: E9 not in the bank"):
        bank.run(u, y, estimators=["E9"])
    with pytest.raises(ValueError, match="p: expected"):
        bank.run(u, y, p=np.ones(3))
    with pytest.raises(ValueError, match="decimate"):
        bank.run(u, y, decimate=0)
    with pytest.raises(ValueError, match="must match"):
        bank.run(u, np.zeros((4, 2)))
