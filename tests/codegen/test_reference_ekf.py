"""The generated C EKF bank against EKFs written here by hand: a plain numpy EKF and filterpy's.

Neither reference uses modelgen: the scaled ``eha`` model, its Jacobian and the filter are written
out by hand from the equations in ``benchmarks/eha_peers.py`` (shared with ``ehafdd bench``;
constants are read by name from the manifest, the runtime's side of the contract).  The data is a noisy closed-loop run of the truth model (``eha_truth``).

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

from runtime.engine.bank import Bank
from runtime.io.config import parse_config
from runtime.contract.loader import load_manifest
from runtime.engine.truth import Truth
from runtime.bench.peers import load_peers
from runtime.io.scenario import PAPER_COMMAND

_peers = load_peers()
EhaModel, FilterpyEha, reference_run = _peers.EhaModel, _peers.FilterpyEha, _peers.reference_run
STATE_NAMES, MEASUREMENTS, BANK = _peers.STATE_NAMES, _peers.MEASUREMENTS, _peers.BANK

pytestmark = pytest.mark.codegen

N = 10_000
COMMAND = PAPER_COMMAND.as_tuple()
TOL = 1e-9
FLOOR_Z = 1e-3

TUNING = {
    "filter": {
        # lively enough that Ksd and beta move away from nominal within the 0.1 s of data
        "q_rate": {"x": 0.01, "v": 1.0, "Pm": 10.0, "Ksd": 1.0, "beta": 1.0},
        "p0_std": {"x": 0.1, "v": 0.1, "Pm": 0.5, "Ksd": 0.3, "beta": 0.3},
        "r_std": {"x": 20e-6, "pm": 0.05e6},
        "E3": {"r_std": {"pm": 0.1e6}, "p0_std": {"beta": 0.2}},
    },
}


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


def test_coulomb_friction_matches_the_hand_derived_reference_and_the_floor(bank, cfg, data,
                                                                            manifest, full_run):
    """The model's Coulomb friction (nominal Fc = 0, so the tests above never see it) against the
    hand-derived reference and the bench's hand-written C floor, both with Fc = 2,000 N."""
    from runtime.contract.build import build_library
    from runtime.contract.loader import c_ptr
    u, y = data
    changes = {"Fc": 2000.0}
    run = bank.run(u, y, p=bank.constants(**changes))
    other = EhaModel({**{c["name"]: c["value"] for c in manifest["constants"]}, **changes},
                     manifest["T"])
    for e, (name, uses) in enumerate(BANK.items()):
        z_ref, P_ref, _, _ = reference_run(other, cfg, e, uses, u, y)
        assert_matches(f"{name} Coulomb", run.z[:, e], run.P[:, e], z_ref, P_ref)
    assert rel_state(run.z[:, 0], full_run.z[:, 0]) > 1e-3       # the friction did matter
    floor = _peers.FloorBank(bank, build_library, c_ptr)
    floor.config = cfg
    floor.constants[_peers.FLOOR_CONSTANTS.index("Fc")] = changes["Fc"]
    z, P, _, _ = floor.run(u, y, decimate=1, keep_P=True)
    for e, name in enumerate(BANK):
        assert_matches(f"floor {name} Coulomb", z[:, e], P[:, e], run.z[:, e], run.P[:, e])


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
