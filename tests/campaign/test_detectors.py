"""Residual tests against brute-force references: the CUSUM recursion, the GLR on a known mean
shift, the chi-square tail (closed forms, scipy where installed), the persisted peaks against the
flags they bound, the isolation with innovation columns against the paper's, the settling rule
against ``residuals.evaluate``, and threshold design against the exact false-alarm rate of white
noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.io.config import load_config
from runtime.fdi.design import design_threshold, nominal_nis_threshold
from runtime.fdi.detectors import cusum, glr_mean_shift, persisted_peaks, settle, window_min, windowed_mean
from runtime.fdi.diagnosis import extended_dmatrix, isolate_columns
from runtime.fdi.stats import chi2_isf, chi2_logsf, chi2_sf, poisson_upper, wilson_interval
from runtime.io.detector_config import parse_detectors
from runtime.fdi.diagnosis import dmatrix_from_manifest, isolate
from runtime.errors import ConfigError
from runtime.contract.loader import load_manifest
from runtime.fdi.residuals import evaluate, persist


@pytest.fixture(scope="module")
def manifest():
    return load_manifest("eha")


# -- chi-square ----------------------------------------------------------------------------------

@pytest.mark.parametrize("x", [0.01, 0.5, 1.0, 3.84, 10.0, 40.0, 200.0])
def test_chi2_closed_forms_for_one_and_two_degrees(x):
    assert chi2_sf(x, 2) == pytest.approx(math.exp(-x / 2), rel=1e-12)
    assert chi2_sf(x, 1) == pytest.approx(math.erfc(math.sqrt(x / 2)), rel=1e-12)


def test_chi2_against_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 3, 4, 7, 50, 51, 100, 400):
        for q in (0.5, 1e-3, 1e-9, 1e-14):
            x = stats.chi2.isf(q, df)
            assert chi2_sf(x, df) == pytest.approx(q, rel=1e-9)
            assert chi2_isf(q, df) == pytest.approx(x, rel=1e-9)


def test_distributions_are_scipy_stats_numbers_bit_for_bit():
    """runtime.fdi.stats calls scipy.special, not scipy.stats (a slow import for every campaign
    worker): the tails, quantiles and Wilson intervals are scipy.stats' own floats."""
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 3, 5, 10, 40, 100):
        for x in (1e-3, 0.5, 3.0, 20.0, 39.0, 41.0, 200.0, 700.0, 3000.0):
            assert chi2_sf(x, df) == float(stats.chi2.sf(x, df)), (x, df)
            assert chi2_logsf(x, df) == float(stats.chi2.logsf(x, df)), (x, df)
        for q in (1e-12, 1e-6, 0.01, 0.5, 0.99):
            assert chi2_isf(q, df) == float(stats.chi2.isf(q, df)), (q, df)
    for n in (1, 2, 7, 40, 230, 2200):
        for k in sorted({0, 1, n // 3, n - 1, n}):
            for conf in (0.9, 0.95, 0.99):
                ci = stats.binomtest(k, n).proportion_ci(conf, method="wilson")
                assert wilson_interval(k, n, conf) == (float(ci.low), float(ci.high)), (k, n)


def test_chi2_isf_inverts_sf_and_rejects_bad_input():
    for df in (1, 2, 5, 100):
        for p in (0.3, 1e-4, 1e-10):
            assert chi2_sf(chi2_isf(p, df), df) == pytest.approx(p, rel=1e-9)
    with pytest.raises(ValueError, match="df"):
        chi2_sf(1.0, 0)
    with pytest.raises(ValueError, match="probability"):
        chi2_isf(1.5, 2)


def test_poisson_upper_bound_is_the_rule_of_three():
    assert poisson_upper(0, 1.0) == pytest.approx(-math.log(0.05), rel=1e-9)
    assert poisson_upper(0, 2.0) == pytest.approx(2.995732 / 2, rel=1e-6)


def test_nominal_nis_threshold_is_the_chi_square_quantile_of_the_window_sum():
    p = 1.0 * 1e-4 / 3600
    assert nominal_nis_threshold(2, 1, 1e-4, 1.0) == pytest.approx(-2 * math.log(p), rel=1e-9)
    assert nominal_nis_threshold(1, 50, 1e-4, 1.0, 3) == pytest.approx(
        chi2_isf(p / 3, 50) / 50, rel=1e-12)


# -- statistics against brute force --------------------------------------------------------------

def cusum_reference(z, drift, dt, start):
    out = np.zeros_like(z)
    gp = np.zeros(z.shape[1:])
    gm = np.zeros(z.shape[1:])
    for k in range(start, len(z)):
        gp = np.maximum(0.0, gp + (z[k] - drift) * dt)
        gm = np.maximum(0.0, gm + (-z[k] - drift) * dt)
        out[k] = np.maximum(gp, gm)
    return out


@pytest.mark.parametrize("seed", range(5))
def test_cusum_equals_the_recursion(seed):
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1, (600, 4)) + np.where(np.arange(600) > 300, 1.5, 0.0)[:, None]
    z[::7, 1] *= -3
    start = int(rng.integers(0, 50))
    got = cusum(z, 0.5, 1e-4, start)
    np.testing.assert_allclose(got, cusum_reference(z, 0.5, 1e-4, start), rtol=1e-9, atol=1e-15)
    assert np.all(got[:start] == 0)


def glr_reference(z, window, dt, start):
    out = np.zeros_like(z)
    for k in range(start, len(z)):
        best = np.zeros(z.shape[1:])
        for m in range(1, min(window, k - start + 1) + 1):
            s = z[k - m + 1:k + 1].sum(axis=0)
            best = np.maximum(best, s * s / (2 * m))
        out[k] = dt * best
    return out


@pytest.mark.parametrize("seed", range(3))
def test_glr_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1, (300, 3))
    np.testing.assert_allclose(glr_mean_shift(z, 25, 1e-4, 10), glr_reference(z, 25, 1e-4, 10),
                               rtol=1e-9, atol=1e-15)


def test_glr_on_a_known_mean_shift():
    """Noise-free: the statistic is dt m mu^2 / 2 for a shift of mu that began m samples ago; with
    unit white noise the change is detected within a few samples of the shift and the
    maximising age recovers the change time."""
    n, k0, mu, w, dt = 400, 200, 0.8, 60, 1e-3
    z = np.zeros((n, 1))
    z[k0:] = mu
    g = glr_mean_shift(z, w, dt)[:, 0]
    ages = np.minimum(np.arange(n) - k0 + 1, w)
    np.testing.assert_allclose(g[k0:], dt * ages[k0:] * mu ** 2 / 2, rtol=1e-12)
    assert np.all(g[:k0] == 0)
    rng = np.random.default_rng(7)
    hits, early = [], 0
    for _ in range(200):
        zn = rng.normal(0, 1, (n, 1))
        zn[k0:] += 3.0
        gn = glr_mean_shift(zn, w, 1.0)[:, 0]
        h = 15.0                                   # far above the no-change statistic
        early += int(np.any(gn[:k0] > h))
        hits.append(int(np.argmax(gn > h)) - k0)
    assert early == 0
    assert 0 <= np.median(hits) <= 5 and max(hits) < 15


def test_windowed_mean_and_window_min_equal_brute_force():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(257, 2))
    x[5, 0] = np.nan
    for w in (1, 2, 3, 8, 31, 64, 257):
        wm = windowed_mean(x, w)
        xm = window_min(np.nan_to_num(x), w)
        for k in range(len(x)):
            if k < w - 1:
                assert np.all(np.isnan(wm[k])) and np.all(xm[k] == -np.inf)
            else:
                np.testing.assert_allclose(wm[k], np.nan_to_num(x)[k - w + 1:k + 1].mean(0),
                                           rtol=1e-10, atol=1e-12)
                np.testing.assert_array_equal(xm[k], np.nan_to_num(x)[k - w + 1:k + 1].min(0))


@pytest.mark.parametrize("seed", range(10))
def test_persisted_peak_is_the_exact_boundary_of_the_flag(seed):
    """A flag with persistence n_on (and any clearing time) is raised before ``split`` exactly
    when the threshold is below the 'pre' peak, and rises at or after ``split`` exactly when
    some n_on-long stretch ending there lies above it."""
    rng = np.random.default_rng(seed)
    stat = np.repeat(rng.normal(size=80), rng.integers(1, 9, size=80))[:, None]
    n_on, n_off = int(rng.integers(1, 10)), int(rng.integers(1, 10))
    split = int(rng.integers(1, len(stat) - 1))
    pre, post = persisted_peaks(stat, n_on, split)
    for h in np.linspace(-2, 2, 41):
        flag = persist(stat[:, 0] > h, n_on, n_off)
        assert flag[:split].any() == (pre[0] > h)
        runs = [k for k in range(max(split, n_on - 1), len(stat))
                if np.all(stat[k - n_on + 1:k + 1, 0] > h)]
        assert bool(runs) == (post[0] > h)


# -- isolation with the innovation columns, and settling ------------------------------------------

def test_extended_dmatrix_is_table_2_plus_the_innovation_columns(manifest):
    xdm = extended_dmatrix(manifest)
    assert xdm.columns == ("FS1", "FS2", "FS3", "BM1", "BM2", "BM3", "NIS1", "NIS2", "NIS3")
    rows = {f: list(xdm.matrix[i]) for i, f in enumerate(xdm.base.faults)}
    assert rows == {"lvdt": [1, 1, 0, 1, 1, 0, 1, 1, 0],
                    "pressure": [1, 0, 1, 1, 0, 1, 1, 0, 1],
                    "flex_seal": [1, 1, 1, 0, 0, 0, 0, 0, 0],
                    "bulk_modulus": [0, 0, 0, 1, 1, 1, 0, 0, 0]}


def test_isolation_on_the_parameter_columns_is_the_papers(manifest):
    xdm = extended_dmatrix(manifest)
    dm = dmatrix_from_manifest(manifest)
    mask = xdm.mask(["cusum"])
    for code in range(64):
        sig6 = np.array([(code >> j) & 1 for j in range(6)], dtype=bool)
        for nis in ([0, 0, 0], [1, 0, 1]):             # columns outside the mask are ignored
            sig = np.concatenate([sig6, np.array(nis, dtype=bool)])
            assert isolate_columns(xdm, sig, mask) == isolate(dm, sig6)


@pytest.mark.parametrize("nis, params, expected", [
    ([1, 1, 0], None, "lvdt"), ([1, 0, 1], None, "pressure"), ([1, 1, 1], None, "unknown"),
    ([1, 0, 0], None, "unknown"), ([0, 0, 0], None, "none"),
    ([1, 1, 0], [0, 0, 0, 0, 0, 0], "lvdt"),             # the innovations isolate first
    ([1, 1, 1], [1, 1, 1, 0, 0, 0], "flex_seal"),        # transient NIS of a process fault
    ([1, 0, 0], [0, 0, 0, 1, 1, 1], "bulk_modulus"),
    ([0, 0, 1], [1, 1, 0, 1, 1, 0], "unknown"),          # E3's innovations rule out the LVDT
])
def test_isolation_with_innovations(manifest, nis, params, expected):
    xdm = extended_dmatrix(manifest)
    tests = ["nis"] if params is None else ["threshold", "nis"]
    sig = np.array((params or [0] * 6) + nis, dtype=bool)
    assert isolate_columns(xdm, sig, xdm.mask(tests)) == expected


@pytest.mark.parametrize("seed", range(12))
def test_settle_reproduces_the_papers_evaluation(manifest, seed):
    dm = dmatrix_from_manifest(manifest)
    rng = np.random.default_rng(seed)
    n = 600
    est = np.ones((n, 3, 2))
    for _ in range(int(rng.integers(1, 6))):
        a = int(rng.integers(0, n - 1))
        b = int(rng.integers(a + 1, n))
        est[a:b, int(rng.integers(0, 3)), int(rng.integers(0, 2))] = rng.choice([0.3, 0.7, 1.6])
    valid = np.ones((n, 3), bool)
    if seed % 4 == 0:
        valid[400:, 1] = False
    t = np.arange(n) * 1e-3
    ev = evaluate(dm, t, est, np.array([1.0, 1.0]), np.array([0.2, 0.35]), valid, 0.005, 0.005,
                  0.02, 1e-3, 0.01)
    if valid.all():
        v = settle(t, ev.flags, lambda row: isolate(dm, row), 20, False)
        assert (v["diagnosis"], v["settled_at"], v["alarm"], v["alarm_at"],
                v["first_flag_at"]) == (ev.diagnosis, ev.settled_at, ev.first_alarm,
                                        ev.first_alarm_at, ev.first_flag_at)
    else:
        # a dead estimator is no evidence: from 400 on the study isolates on E1 and E3 only
        # (runtime.fdi.diagnosis.isolate_live), which never says none; the settled stretches
        # before it are the paper's logic
        dead = ~valid[-1]
        assert ev.diagnosis != "none"
        assert ev.diagnosis == isolate(dm, ev.flags[-1], dead) or ev.settled_at is None \
            or ev.settled_at < t[400]
        v = settle(t[:400], ev.flags[:400], lambda row: isolate(dm, row), 20, False)
        assert v["first_flag_at"] == ev.first_flag_at or ev.first_flag_at >= t[400]


# -- threshold design ----------------------------------------------------------------------------

def _white_noise_peaks(rng, stretches, samples):
    return list(np.abs(rng.normal(size=(stretches, samples))).max(axis=1))


def _exact_threshold(samples, stretch_h, rate):
    """h with P(max of `samples` |N(0,1)| > h) = rate * stretch duration (bisection)."""
    p = rate * stretch_h
    lo, hi = 0.0, 20.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        q = 1.0 - (1.0 - math.erfc(mid / math.sqrt(2))) ** samples
        lo, hi = (mid, hi) if q > p else (lo, mid)
    return 0.5 * (lo + hi)


def test_threshold_design_reproduces_the_target_rate_on_white_noise():
    """Stretches of 1 s of white noise sampled at 1 kHz: designed from 3600 stretches (1 h) for
    100 false alarms per hour, the threshold is the exact one within 2 %, and fresh noise raises
    the target number of alarms (within 3 sigma)."""
    rng = np.random.default_rng(11)
    n, samples, stretch_h = 3600, 1000, 1.0 / 3600
    d = design_threshold(_white_noise_peaks(rng, n, samples), n * stretch_h, 100.0)
    assert d["method"] == "empirical"
    assert d["threshold"] == pytest.approx(_exact_threshold(samples, stretch_h, 100.0), rel=0.02)
    fresh = _white_noise_peaks(rng, n, samples)
    k = sum(p > d["threshold"] for p in fresh)
    assert abs(k - 100) < 3 * math.sqrt(100)


def test_threshold_design_extrapolates_below_the_resolution_and_says_so():
    """0.1 h of data cannot resolve 1 false alarm per hour: the tail fit extrapolates by a factor
    10, the method says ``tail``, and the threshold is the exact one within 6 % (over seeds; on
    these steep Gaussian tails that is within a factor 2 of the rate)."""
    n, samples, stretch_h = 360, 1000, 1.0 / 3600
    exact = _exact_threshold(samples, stretch_h, 1.0)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        d = design_threshold(_white_noise_peaks(rng, n, samples), n * stretch_h, 1.0)
        assert d["method"] == "tail"
        assert d["threshold"] == pytest.approx(exact, rel=0.06)
    zeros = design_threshold([0.0] * 50, 0.01, 1.0, fallback=0.7)
    assert zeros["method"] == "insufficient" and zeros["threshold"] == 0.7


# -- configuration -------------------------------------------------------------------------------

def test_detector_defaults_and_errors_name_the_field(manifest):
    rc = load_config(manifest).residuals
    det = parse_detectors(None, manifest, rc, "bank.toml")
    assert det.combine == ("threshold", "nis") and det.cusum.drift == 0.5
    assert list(det.nis.columns) == ["NIS1", "NIS2", "NIS3"]
    assert det.nis.threshold[0] > det.nis.threshold[1]                  # df 2 vs df 1
    d = parse_detectors({"cusum": {"threshold": {"BM3": 0.1}}}, manifest, rc, "b.toml")
    assert d.cusum.threshold[5] == 0.1 and d.cusum.threshold[0] == det.cusum.threshold[0]
    for data, needle in [
        ({"cusum": {"threshold": {"XX1": 1.0}}}, "detectors.cusum.threshold.XX1: unknown column"),
        ({"glr": {"window_s": -1}}, "detectors.glr.window_s: expected a positive number, got -1"),
        ({"combine": ["paper"]}, "detectors.combine: expected a list of distinct test names"),
        ({"nis": {"drift": 1.0}}, "detectors.nis.drift: unknown key"),
        ({"period_s": 1e-7}, "detectors.period_s: 1e-07 s is shorter than the sample period"),
    ]:
        with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
            parse_detectors(data, manifest, rc, "b.toml")


def test_heavy_tails_are_not_extrapolated_as_exponential():
    """Peaks with a generalized Pareto tail (shape 0.3): the exponential tail puts the threshold
    for 1e-4 per hour more than 20 % below the exact one in most of 20 draws of 4,000 stretches;
    with ``heavy_tails`` (the larger of the exponential and the fitted Pareto tail) in at most 3.
    On exponential peaks the option stays within 10 % below and 20 % above the exact
    threshold (ln 10^4)."""
    from scipy import stats
    exact = stats.genpareto.isf(1e-4, 0.3)
    low_exp = low_heavy = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        pk = list(stats.genpareto.rvs(0.3, size=4000, random_state=rng))
        a = design_threshold(pk, 4000.0, 1e-4)
        b = design_threshold(pk, 4000.0, 1e-4, heavy_tails=True)
        assert b["threshold"] >= a["threshold"] and b["fit"]["xi"] is not None
        low_exp += a["threshold"] < 0.8 * exact
        low_heavy += b["threshold"] < 0.8 * exact
        c = design_threshold(list(rng.exponential(1.0, 4000)), 4000.0, 1e-4, heavy_tails=True)
        assert 0.9 < c["threshold"] / math.log(1e4) < 1.2
    assert low_exp >= 10 and low_heavy <= 3
    # too few excesses to pin a shape: the exponential tail alone
    few = design_threshold(list(np.random.default_rng(1).pareto(2.0, 60)), 60.0, 1e-3,
                           heavy_tails=True)
    assert few["method"] == "tail"
