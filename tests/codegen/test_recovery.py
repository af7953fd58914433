"""Recovery without init in the generated bank loop (spec R6): a diverged estimator re-initialises
from the z0 and P0 its state carries after recover_n clean samples in a row, rejoins, raises no
flag before its warm-up ends, and the chunked run is bit-identical to the single call.

The data: a fault-free simulation of the paper's command (eha truth, 0.5 s at 10 us), into which
50 samples of a garbage LVDT reading (1e6 m, finite) are written at 0.1 s.  That reliably kills
E2 (position only: its state turns non-finite within 30 samples); E1 keeps a finite, wrong state
(no divergence) and E3 does not read x.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.errors import ConfigError
from runtime.io.config import parse_config
from runtime.io.plant import plant_vector
from runtime.io.scenario import parse_scenario
from runtime.studies.study import fault_records

E2 = 1
SPIKE_K, SPIKE_N, SPIKE = 10_000, 50, 1e6
N = 50_001
CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}


def _fault_free(bank: Bank, truth: Truth, n: int, seed: int = 3):
    """Inputs and measurements of a fault-free simulation at every sample: (u, y)."""
    sc = parse_scenario({"name": "fault-free", "duration_s": (n - 1) * truth.T, "seed": seed,
                         "command": CMD}, "fault-free")
    p = plant_vector(sc.plant, truth.manifest, "plant", base=truth.p)
    faults, schedules = fault_records(sc, truth, bank, p)
    carry = truth.start(np.random.SeedSequence(sc.seed), p=p)
    cmd = (sc.command.offset_deg, sc.command.amplitude_deg, sc.command.omega_rad_s)
    rec, _ = truth.run(carry, n, cmd, faults, schedules, keep_truth=False)
    return (truth.signals(bank.input_names, rec, 0, cmd),
            truth.signals(bank.measurement_names, rec, 0, cmd))


def _with_recover_s(bank: Bank, recover_s: float) -> Bank:
    rc = dataclasses.replace(bank.config.residuals, recover_s=recover_s)
    return Bank(bank.model, config=dataclasses.replace(bank.config, residuals=rc),
                library=bank.library_path)


@pytest.fixture(scope="module")
def bank(needs_cc):
    return Bank("eha")


@pytest.fixture(scope="module")
def data(bank):
    u, y = _fault_free(bank, Truth(bank.manifest["truth"]), N)
    garbage = y.copy()
    garbage[SPIKE_K:SPIKE_K + SPIKE_N, 0] = SPIKE
    return u, y, garbage


@pytest.fixture(scope="module")
def recovered(bank, data):
    u, _, y = data
    run = bank.run(u, y, flags=bank.flag_settings())
    return run


def _diverged_at(bank: Bank, run) -> np.ndarray:
    """The last divergence of each estimator, as the state keeps it (also after a recovery)."""
    return run.state[:, bank.layout["diverged_k"]].astype(np.int64)


def test_the_state_layout_carries_the_recovery(bank):
    lay, n_x = bank.layout, bank.dims["n_x"]
    for key in ("z0", "P0", "recover_n", "rejoin_warmup_n", "clean_run", "warm_until",
                "recoveries", "recovered_k"):
        assert key in lay
    assert lay["P0"] == lay["z0"] + n_x and lay["recover_n"] == lay["P0"] + n_x * n_x
    st = bank.initial_state()
    np.testing.assert_array_equal(st[:, lay["z0"]:lay["z0"] + n_x], bank.config.z0)
    np.testing.assert_array_equal(st[:, lay["P0"]:lay["P0"] + n_x * n_x],
                                  bank.config.p0.reshape(3, -1))
    # 0.02 s and 0.03 s at T = 10 us
    assert list(st[:, lay["recover_n"]]) == [2000.0] * 3
    assert list(st[:, lay["rejoin_warmup_n"]]) == [3000.0] * 3
    assert bank.recovery_settings() == {"recover_n": 2000, "rejoin_warmup_n": 3000}


def test_the_fault_free_run_never_recovers(bank, data):
    u, y, _ = data
    run = bank.run(u, y, flags=bank.flag_settings())
    assert list(run.status) == [0, 0, 0]
    assert list(run.recoveries) == [0, 0, 0] and list(run.recovered_k) == [-1, -1, -1]
    assert np.isfinite(run.z).all() and not run.flags.any()


def test_a_diverged_estimator_reinitialises_after_recover_n_clean_samples(bank, data, recovered):
    run, lay = recovered, bank.layout
    kd = _diverged_at(bank, run)[E2]
    # the garbage killed E2 within its 50 samples; E1 and E3 never diverged
    assert SPIKE_K < kd < SPIKE_K + SPIKE_N
    assert list(run.recoveries) == [0, 1, 0]
    assert run.recovered_k[E2] == kd + 2000                 # exactly recover_n clean samples later
    assert list(run.recovered_k[[0, 2]]) == [-1, -1]
    assert list(run.status) == [0, 0, 0]
    st = run.state[E2]
    assert st[lay["warm_until"]] == kd + 2000 + 3000
    assert st[lay["clean_run"]] == 0.0
    # the rows: finite before, NaN from the divergence up to the re-initialisation, whose row is
    # valid (that sample only initialises) and holds the parameters of z0 and the physical
    # states of the live estimator with no flag up: E1 is live but flagged (the garbage threw
    # its estimates), so E3, as it stood before this sample's step; finite after
    k = run.k
    z = run.z[:, E2]
    rk = run.recovered_k[E2]
    assert np.isfinite(z[k < kd]).all()
    assert np.isnan(z[(k >= kd) & (k < rk)]).all()
    n_s = sum(s["kind"] != "parameter" for s in bank.manifest["states"])
    np.testing.assert_array_equal(z[k == rk][0][n_s:], bank.config.z0[E2][n_s:])
    np.testing.assert_array_equal(z[k == rk][0][:n_s], run.z[k == rk - 1, 2][0][:n_s])
    assert recovered.flags[k == rk - 1, 0].any() and not recovered.flags[k == rk - 1, 2].any()
    assert np.isfinite(z[k >= rk]).all()


def test_the_rejoined_estimator_converges_back_to_nominal(bank, data, recovered):
    """Over the last 0.1 s (0.28 s after the rejoin) E2's Ksd and beta read within 3 % of
    nominal (the flag thresholds are 20 % and 35 %), and within 0.5 % of what E2 reads on the
    same data when it never diverged: the restarted filter has forgotten its restart (measured
    1e-4 there; 0.1 s after the rejoin beta still reads 4 % apart, E2 sees beta through x only)."""
    u, y, _ = data
    nominal = np.array([s["nominal"] for s in bank.manifest["states"] if s["kind"] == "parameter"])
    tail = recovered.k >= N - 10_000
    after = recovered.x[tail, E2, 3:].mean(axis=0) / nominal
    clean = bank.run(u, y).x[tail, E2, 3:].mean(axis=0) / nominal
    assert np.all(np.abs(after - 1) < 0.03), after
    assert np.all(np.abs(after - clean) < 0.005), (after, clean)
    assert not recovered.flags[:, E2].any()


def test_no_flag_before_warm_until(bank, data):
    """With thresholds so small that every healthy, warmed-up sample raises E2's flags (n_on 1),
    the flags are 0 from the divergence until warm_until and rise exactly there."""
    u, _, y = data
    fs = dict(bank.flag_settings(), thresholds=np.full(2, 1e-12), n_on=1, n_off=1)
    run = bank.run(u, y, flags=fs)
    kr = run.recovered_k[E2]
    warm_until = kr + 3000
    kd = _diverged_at(bank, run)[E2]
    f = run.flags[:, E2].all(axis=1)
    k = run.k
    assert f[(k >= fs["warmup"]) & (k < kd)].all()          # up before the divergence
    assert not f[(k >= kd) & (k < warm_until)].any()        # down while dead and warming up
    assert f[k >= warm_until].all()                         # up again from warm_until
    assert k[(k >= kd) & f][0] == warm_until


def test_recover_s_zero_leaves_it_dead(bank, data):
    u, _, y = data
    off = _with_recover_s(bank, 0.0)
    assert off.recovery_settings()["recover_n"] == 0
    run = off.run(u, y, flags=off.flag_settings())
    assert run.status[E2] != 0 and run.recoveries[E2] == 0 and run.recovered_k[E2] == -1
    kd = run.diverged_k[E2]
    assert SPIKE_K < kd < SPIKE_K + SPIKE_N
    assert np.isnan(run.z[run.k >= kd, E2]).all()
    assert run.state[E2, off.layout["clean_run"]] == 0.0     # nothing counted


@pytest.mark.parametrize("channel, delays", [("x", True), ("u", True), ("pm", False)])
def test_a_missing_sample_is_not_counted(bank, data, recovered, channel, delays):
    """A NaN in an input or in E2's own measurement x, 1500 samples into the dead time, is not a
    clean sample: the recovery comes one sample later; a NaN in pm, which E2 does not use,
    changes nothing."""
    u, _, y = data
    kd = _diverged_at(bank, recovered)[E2]
    u, y = u.copy(), y.copy()
    miss = kd + 1500
    if channel == "u":
        u[miss, 0] = np.nan
    else:
        y[miss, bank.measurement_names.index(channel)] = np.nan
    run = bank.run(u, y)
    assert _diverged_at(bank, run)[E2] == kd
    assert run.recoveries[E2] == 1
    assert run.recovered_k[E2] == (kd + 2001 if delays else kd + 2000)


def test_missing_samples_delay_or_prevent_the_recovery(bank, data, recovered):
    """x present at every other sample while dead (as between the samples of a recording at
    2 T): the recovery comes after 2000 present samples, 4000 samples on; x missing for good:
    no recovery, however long."""
    u, _, y = data
    kd = _diverged_at(bank, recovered)[E2]
    y2 = y.copy()
    y2[kd + 1::2, 0] = np.nan
    run = bank.run(u, y2)
    assert run.recoveries[E2] == 1
    assert run.recovered_k[E2] == kd + 2 * 2000
    y3 = y.copy()
    y3[kd + 1:, 0] = np.nan
    run = bank.run(u, y3)
    assert run.status[E2] != 0 and run.recoveries[E2] == 0 and run.recovered_k[E2] == -1
    assert run.state[E2, bank.layout["clean_run"]] == 0.0


def test_repeated_divergence_counts_recoveries(bank, data, recovered):
    u, _, y = data
    kr = recovered.recovered_k[E2]
    y = y.copy()
    y[kr + 6000:kr + 6000 + SPIKE_N, 0] = SPIKE              # a second burst after the rejoin
    run = bank.run(u, y)
    kd2 = _diverged_at(bank, run)[E2]
    assert kr + 6000 < kd2 < kr + 6000 + SPIKE_N              # diverged_k: the last divergence
    assert run.recoveries[E2] == 2 and run.recovered_k[E2] == kd2 + 2000


@pytest.mark.parametrize("decimate", [1, 7])
def test_chunked_runs_are_bit_identical(bank, data, decimate):
    u, _, y = data
    fs = bank.flag_settings()
    one = bank.run(u, y, decimate=decimate, flags=fs)
    st = bank.initial_state()
    cuts = [0, 1, 4_321, SPIKE_K + 10, SPIKE_K + 11, 12_000, 12_040, 17_777, N]
    parts = [bank.run(u[a:b], y[a:b], state=st, decimate=decimate, flags=fs)
             for a, b in zip(cuts, cuts[1:])]
    assert one.recoveries[E2] == 1
    for name in ("k", "z", "P", "nu", "nis", "flags"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(one, name), err_msg=name)
    np.testing.assert_array_equal(parts[-1].state, one.state)
    np.testing.assert_array_equal(parts[-1].recoveries, one.recoveries)
    np.testing.assert_array_equal(parts[-1].recovered_k, one.recovered_k)


@pytest.mark.parametrize("value", [-0.01, float("nan"), "soon", True])
def test_recover_s_is_validated(bank, value):
    with pytest.raises(ConfigError, match=r"residuals\.recover_s"):
        parse_config({"residuals": {"recover_s": value}}, bank.manifest, "bank.toml")


def test_recover_s_from_a_file_sets_recover_n(bank):
    cfg = parse_config({"residuals": {"recover_s": 0.005}}, bank.manifest, "bank.toml")
    assert cfg.residuals.recover_s == 0.005
    b = Bank(bank.model, config=cfg, library=bank.library_path)
    assert b.recovery_settings()["recover_n"] == 500
    assert (b.initial_state()[:, b.layout["recover_n"]] == 500).all()
    assert parse_config({}, bank.manifest).residuals.recover_s == 0.02


@pytest.mark.parametrize("model", ["eha_f32", "eha_current"])
def test_other_builds_recover_the_same_way(needs_cc, model):
    """The single-precision build (counters as floats) and a model whose input is the command
    run the same loop: E2 dies in the garbage and re-initialises recover_n samples later."""
    b = Bank(model)
    u, y = _fault_free(b, Truth(b.manifest["truth"]), 20_001)
    y[SPIKE_K:SPIKE_K + SPIKE_N, 0] = SPIKE
    run = b.run(u, y, flags=b.flag_settings())
    kd = _diverged_at(b, run)[E2]
    assert SPIKE_K < kd < SPIKE_K + SPIKE_N
    assert list(run.recoveries) == [0, 1, 0] and run.recovered_k[E2] == kd + 2000
    assert np.isfinite(run.z[run.k >= kd + 2000, E2]).all()
