"""Residual tests beyond the paper's fixed threshold, their flags, isolation and threshold design.

The tests, each evaluated on the stored histories of one run (time first):

``threshold``  the paper's test: ``|r| > threshold_p`` held for ``persistence_s``
               (:mod:`runtime.residuals`; its verdict is the run's ``StudyData.evaluation``).
``cusum``      two-sided CUSUM of the normalised parameter residual ``z = r / scale_p``
               (``r = theta_hat / theta_nominal - 1``; ``scale_p`` defaults to the paper's
               threshold, so ``z = 1`` is where the paper's test flags).
``glr``        windowed generalised likelihood ratio for a change of the mean of ``z``.
``nis``        the windowed mean of each estimator's normalised innovation squared, a chi-square
               statistic with ``df = n_z`` (the estimator's number of measurements) per sample.

The parameter tests raise one flag per estimator and parameter (the D-matrix columns ``FS1 ..
BM3``); the NIS test one flag per estimator (``NIS1 .. NIS3``).  The D-matrix gains those columns,
derived like the others from the bank's structure (:func:`extended_dmatrix`), and every test's flags
go through the same isolation (:func:`isolate_columns`, the paper's logic) and the same settling
rule as the paper's test (:func:`settle`).  ``combined`` joins the flags of the tests listed in
``[detectors] combine``.

Threshold design (:func:`design_threshold`) picks, from fault-free stretches, the threshold of one
flag for a target false-alarm rate per hour; :func:`design_detectors` does it for every test and
returns the bank configuration's ``[detectors]`` table.  Everything here is pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .diagnosis import NONE, UNKNOWN, DMatrix, dmatrix_from_manifest
from .errors import ConfigError
from .residuals import persist

TESTS = ("threshold", "cusum", "glr", "nis")
PARAMETER_TESTS = ("threshold", "cusum", "glr")
ALL_TESTS = TESTS + ("combined",)


# -- chi-square distribution (exact for integer degrees of freedom; no scipy) --------------------

def _logsumexp(values: list[float]) -> float:
    m = max(values)
    if m == -math.inf:
        return -math.inf
    return m + math.log(math.fsum(math.exp(v - m) for v in values))


def chi2_logsf(x: float, df: int) -> float:
    """log P(X > x) for X ~ chi-square with integer ``df`` degrees of freedom.

    Notes
    -----
    Closed forms of the regularised upper incomplete gamma function ``Q(df/2, x/2)``: for even df
    ``exp(-x/2) sum_{k<df/2} (x/2)^k / k!``; for odd df ``erfc(sqrt(x/2))
    + exp(-x/2) sum_{k<(df-1)/2} (x/2)^(k+1/2) / Gamma(k+3/2)``.  Summed in log space, so large
    df and far tails stay accurate.

    Examples
    --------
    >>> round(math.exp(chi2_logsf(4.0, 2)), 12) == round(math.exp(-2.0), 12)
    True
    >>> abs(math.exp(chi2_logsf(3.841458820694124, 1)) - 0.05) < 1e-12
    True
    """
    if isinstance(df, bool) or not isinstance(df, (int, np.integer)) or df < 1:
        raise ValueError(f"df: expected a positive integer, got {df!r}")
    if x <= 0:
        return 0.0
    h = 0.5 * x
    lh = math.log(h)
    if df % 2 == 0:
        terms = [-h + k * lh - math.lgamma(k + 1) for k in range(df // 2)]
    else:
        e = math.erfc(math.sqrt(h))
        terms = [math.log(e) if e > 0 else -math.inf]
        terms += [-h + (k + 0.5) * lh - math.lgamma(k + 1.5) for k in range((df - 1) // 2)]
    return min(0.0, _logsumexp(terms))


def chi2_sf(x: float, df: int) -> float:
    """P(X > x) for X ~ chi-square(df), df a positive integer (see :func:`chi2_logsf`)."""
    return math.exp(chi2_logsf(x, df))


def chi2_isf(p: float, df: int) -> float:
    """The x with P(X > x) = p for X ~ chi-square(df): the threshold of false-alarm probability p.

    Examples
    --------
    >>> round(chi2_isf(math.exp(-5.0), 2), 9)      # df 2: the tail is exp(-x/2)
    10.0
    """
    if not 0 < p < 1:
        raise ValueError(f"p: expected a probability in (0, 1), got {p!r}")
    target = math.log(p)
    lo, hi = 0.0, max(1.0, 2.0 * df)
    while chi2_logsf(hi, df) > target:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_logsf(mid, df) > target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


def poisson_upper(count: int, exposure: float, confidence: float = 0.95) -> float:
    """One-sided upper confidence bound of a Poisson rate from ``count`` events in ``exposure``.

    ``chi2_isf(1 - confidence, 2 (count + 1)) / 2 / exposure``; for no event at 95 % that is the
    "rule of three", 2.996 / exposure.
    """
    if exposure <= 0:
        return math.inf
    return chi2_isf(1.0 - confidence, 2 * (int(count) + 1)) / 2.0 / exposure


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k / n ((nan, nan) for n = 0)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


# -- test statistics -------------------------------------------------------------------------------

def _finite(z) -> np.ndarray:
    z = np.asarray(z, dtype=float)
    if np.isfinite(z).all():
        return z
    return np.nan_to_num(z, nan=0.0, posinf=1e300, neginf=-1e300)


def cusum(z: np.ndarray, drift: float, dt: float, start: int = 0) -> np.ndarray:
    """Two-sided CUSUM of a normalised residual, in continuous-time scaling.

    Parameters
    ----------
    z : (n_t, ...) ndarray
        Normalised residual (NaN counts as 0).
    drift : float
        The reference value nu: the statistic grows while ``|z| > nu``.
    dt : float
        Sample period, s.
    start : int
        The statistics are 0 before this sample and start from 0 at it.

    Returns
    -------
    (n_t, ...) ndarray
        ``max(g+, g-)`` with ``g+_k = max(0, g+_{k-1} + (z_k - nu) dt)`` and
        ``g-_k = max(0, g-_{k-1} + (-z_k - nu) dt)`` (units of z times seconds).

    Notes
    -----
    The recursion is evaluated in closed form (Lindley): with ``C_k = sum_{i=start..k} x_i``,
    ``g_k = C_k - min(0, min_{j<=k} C_j)``, which vectorises.
    """
    z = _finite(z)
    out = np.zeros_like(z)
    if start >= len(z):
        return out
    best = np.zeros_like(z[start:])
    for sign in (1.0, -1.0):
        x = (sign * z[start:] - drift) * dt
        c = np.cumsum(x, axis=0)
        g = c - np.minimum(0.0, np.minimum.accumulate(c, axis=0))
        np.maximum(best, g, out=best)
    out[start:] = best
    return out


def glr_mean_shift(z: np.ndarray, window: int, dt: float, start: int = 0) -> np.ndarray:
    """Windowed GLR statistic for a change of the mean of a normalised residual.

    Parameters
    ----------
    z : (n_t, ...) ndarray
        Normalised residual (NaN counts as 0), zero mean before a change.
    window : int
        Longest change age considered, samples (>= 1).
    dt : float
        Sample period, s.
    start : int
        First sample the test sees.

    Returns
    -------
    (n_t, ...) ndarray
        ``g_k = max_{1 <= m <= min(window, k - start + 1)} dt (sum_{i=k-m+1..k} z_i)^2 / (2 m)``:
        the log-likelihood ratio of a mean shift of unknown size that began ``m`` samples ago, for a
        white residual of unit spectral density (units of z^2 times seconds).  0 before ``start``.
    """
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {window!r}")
    z = _finite(z)
    out = np.zeros_like(z)
    n = len(z) - start
    if n <= 0:
        return out
    s = np.concatenate([np.zeros((1,) + z.shape[1:]), np.cumsum(z[start:], axis=0)])
    g = np.zeros((n,) + z.shape[1:])
    buf = np.empty_like(g)
    for m in range(1, min(window, n) + 1):
        b = buf[:n - m + 1]
        np.subtract(s[m:], s[:-m], out=b)      # sums of the last m samples, ending at m-1 ..
        np.multiply(b, b, out=b)
        np.divide(b, m, out=b)
        np.maximum(g[m - 1:], b, out=g[m - 1:])
    out[start:] = 0.5 * dt * g
    return out


def windowed_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` samples (NaN counts as 0); NaN until the first full window."""
    x = np.asarray(x, dtype=float)
    x = np.where(np.isnan(x), 0.0, x)
    out = np.full(x.shape, np.nan)
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {window!r}")
    if window > len(x):
        return out
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    out[window - 1:] = (c[window:] - c[:-window]) / window
    return out


def window_min(x: np.ndarray, window: int) -> np.ndarray:
    """``y_k = min(x_{k-window+1} .. x_k)`` along axis 0; -inf until the first full window.

    Doubling (a sparse table) keeps it O(n log window).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = np.full(x.shape, -np.inf)
    if window < 1:
        raise ValueError(f"window: expected >= 1 samples, got {window!r}")
    if window > n:
        return out
    m, span = x, 1
    while 2 * span <= window:
        m = np.minimum(m[:-span], m[span:])            # m[i] = min(x[i .. i + 2 span - 1])
        span *= 2
    k = n - window + 1
    out[window - 1:] = np.minimum(m[:k], m[window - span:window - span + k])
    return out


def persisted_peaks(stat: np.ndarray, n_on: int, split: int) -> tuple[np.ndarray, np.ndarray]:
    """Largest threshold a flag with persistence ``n_on`` would exceed, before and from ``split``.

    A flag ``stat > h`` held for ``n_on`` samples rises iff some window of ``n_on`` samples has its
    minimum above ``h``; so ``max_k window_min(stat, n_on)_k`` is the exact boundary: the flag
    rises for every ``h`` below it and never above.  ``pre`` takes the windows ending before
    sample ``split``, ``post`` those ending at or after it; -inf where there is none.

    Returns
    -------
    pre, post : (n_cols,) ndarray
    """
    wm = window_min(stat, n_on)
    pre = wm[:split].max(axis=0) if split > 0 else np.full(stat.shape[1:], -np.inf)
    post = wm[split:].max(axis=0) if split < len(stat) else np.full(stat.shape[1:], -np.inf)
    return pre, post


# -- D-matrix with the innovation columns, isolation and settling ---------------------------------

@dataclass(frozen=True)
class ExtendedDMatrix:
    """The D-matrix with one NIS column per estimator after the parameter columns.

    ``matrix[i, j]`` is 1 when fault ``base.faults[i]`` raises flag ``columns[j]``.
    """

    base: DMatrix
    columns: tuple[str, ...]
    matrix: np.ndarray           # (n_faults, n_params * n_est + n_est), int
    estimator_of: np.ndarray     # (n_cols,) estimator index of each column
    parameter_of: np.ndarray     # (n_cols,) parameter index, -1 for a NIS column

    @property
    def n_parameter_columns(self) -> int:
        return int(np.sum(self.parameter_of >= 0))

    def mask(self, names) -> np.ndarray:
        """Boolean column mask of the columns a set of tests uses."""
        names = set(names)
        par = any(t in names for t in PARAMETER_TESTS)
        return np.where(self.parameter_of >= 0, par, "nis" in names).astype(bool)


def extended_dmatrix(manifest: dict) -> ExtendedDMatrix:
    """Derive the D-matrix with NIS columns from which estimator uses which sensor and state.

    Notes
    -----
    A sensor fault corrupts the innovations of every estimator that uses the sensor: its NIS
    columns are the sensor's users.  A parameter fault changes a parameter that every estimator
    carries as an augmented state: the filter explains it by moving that state, so once it has
    followed, the innovations stay consistent.  Its NIS column is 1 only for an estimator that
    does *not* carry the parameter (none in a bank where every filter estimates every parameter,
    as the EHA bank does).
    """
    dm = dmatrix_from_manifest(manifest)
    n_e, n_p = len(dm.estimators), len(dm.parameters)
    carries = np.ones((n_p, n_e), dtype=bool)
    for e, est in enumerate(manifest["bank"]):
        if "states" in est:                      # banks whose filters carry different states
            for p, name in enumerate(dm.parameters):
                carries[p, e] = name in est["states"]
    nis_rows = []
    n_s = int(np.sum(np.array(dm.kinds) == "sensor"))
    for i, kind in enumerate(dm.kinds):
        if kind == "sensor":
            nis_rows.append(dm.uses[i].astype(int))
        else:
            nis_rows.append((~carries[i - n_s]).astype(int))
    matrix = np.hstack([dm.matrix, np.array(nis_rows, dtype=int).reshape(len(dm.faults), n_e)])
    columns = tuple(dm.columns) + tuple(f"NIS{e + 1}" for e in range(n_e))
    est_of = np.concatenate([np.tile(np.arange(n_e), n_p), np.arange(n_e)])
    par_of = np.concatenate([np.repeat(np.arange(n_p), n_e), np.full(n_e, -1)])
    return ExtendedDMatrix(dm, columns, matrix, est_of, par_of)


def isolate_columns(xdm: ExtendedDMatrix, signature, mask) -> str:
    """The paper's isolation logic on the columns a test has (``mask``).

    A parameter fault when all of that parameter's (present) flags are up; a sensor fault when the
    estimators that use the sensor are flagged (by any of their columns) and those that do not are
    clean; else the unique D-matrix row equal to the signature on those columns; else ``unknown``.
    With only the parameter columns this is :func:`runtime.diagnosis.isolate`.
    """
    mask = np.asarray(mask, dtype=bool)
    sig = np.asarray(signature, dtype=bool) & mask
    if not sig.any():
        return NONE
    dm = xdm.base
    n_e = len(dm.estimators)
    flagged = np.zeros(n_e, dtype=bool)
    flagged[xdm.estimator_of[sig]] = True
    n_s = int(np.sum(np.array(dm.kinds) == "sensor"))
    candidates = []
    for i, fault in enumerate(dm.faults):
        if dm.kinds[i] == "parameter":
            cols = (xdm.parameter_of == i - n_s) & mask
            if cols.any() and sig[cols].all():
                candidates.append(fault)
        else:
            users = dm.uses[i]
            if users.any() and flagged[users].all() and not flagged[~users].any():
                candidates.append(fault)
    if len(candidates) == 1:
        return candidates[0]
    exact = [f for i, f in enumerate(dm.faults)
             if np.array_equal(xdm.matrix[i, mask].astype(bool), sig[mask])]
    if len(exact) == 1:
        return exact[0]
    return UNKNOWN


def settle(t: np.ndarray, flags: np.ndarray, isolate_fn, n_settle: int,
           invalid: bool = False) -> dict:
    """The settled diagnosis of a flag history, by the rule of :func:`runtime.residuals.evaluate`.

    Parameters
    ----------
    t : (n_t,) ndarray
    flags : (n_t, n_cols) bool ndarray
    isolate_fn : callable
        Signature row -> candidate.
    n_settle : int
        Samples a candidate must hold to settle.
    invalid : bool
        An estimator diverged: a ``none`` verdict becomes ``unknown``.

    Returns
    -------
    dict
        ``diagnosis`` (candidate of the last settled stretch), ``settled_at`` (its start, for a
        fault), ``alarm``/``alarm_at`` (first settled fault candidate and when it settled),
        ``first_flag_at``.
    """
    n_t = len(t)
    if n_t == 0:
        return {"diagnosis": NONE, "settled_at": None, "alarm": None, "alarm_at": None,
                "first_flag_at": None}
    f8 = flags.astype(np.int8)
    change = np.flatnonzero(np.any(np.diff(f8, axis=0) != 0, axis=1)) + 1
    idx = np.concatenate([[0], change])
    cands, starts = [], []
    for i in idx:
        c = isolate_fn(flags[i])
        if not cands or cands[-1] != c:
            cands.append(c)
            starts.append(int(i))
    ends = starts[1:] + [n_t]
    settled = [(a, b, c) for a, b, c in zip(starts, ends, cands) if b - a >= n_settle]
    alarm = next((r for r in settled if r[2] not in (NONE, UNKNOWN)), None)
    if settled:
        i0, _, diagnosis = settled[-1]
        settled_at = float(t[i0]) if diagnosis not in (NONE, UNKNOWN) else None
    else:
        diagnosis, settled_at = isolate_fn(flags[-1]), None
    if invalid and diagnosis in (NONE, UNKNOWN):
        diagnosis = UNKNOWN
    anyf = np.flatnonzero(flags.any(axis=1))
    return {"diagnosis": diagnosis, "settled_at": settled_at,
            "alarm": alarm[2] if alarm else None,
            "alarm_at": float(t[alarm[0] + n_settle - 1]) if alarm else None,
            "first_flag_at": float(t[anyf[0]]) if anyf.size else None}


# -- configuration -------------------------------------------------------------------------------

@dataclass(frozen=True)
class TestConfig:
    """One residual test: per-column thresholds, persistence, and the test's own parameter."""

    name: str
    columns: tuple[str, ...]
    threshold: np.ndarray        # (n_cols,) in the statistic's units
    persistence_s: float
    clear_s: float
    drift: float = 0.0           # cusum: reference value nu, in units of the residual scale
    window_s: float = 0.0        # glr: longest change age; nis: averaging window


@dataclass(frozen=True)
class DetectorConfig:
    """The ``[detectors]`` table of a bank configuration, validated and completed with defaults."""

    period_s: float
    combine: tuple[str, ...]
    cusum: TestConfig
    glr: TestConfig
    nis: TestConfig
    nominal_false_alarms_per_hour: float
    source: str
    scale: dict[str, float]      # parameter name -> the relative residual that makes z = 1

    def test(self, name: str) -> TestConfig:
        return getattr(self, name)


DEFAULTS = {
    "period_s": 1e-4,
    "combine": ["threshold", "nis"],
    "nominal_false_alarms_per_hour": 1.0,
    "cusum": {"drift": 0.5, "threshold": 0.0025, "persistence_s": 0.0},
    "glr": {"window_s": 0.01, "threshold": 0.0025, "persistence_s": 0.0},
    "nis": {"window_s": 0.0005, "persistence_s": 0.0002, "clear_s": 0.05},
}


def _num(where: str, value, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        kind = "positive" if positive else "non-negative"
        raise ConfigError(f"{where}: expected a finite {kind} number, got {value!r}")
    return v


def _keys(where: str, table, allowed) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    for k in table:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}: unknown key; expected one of {', '.join(allowed)}")
    return table


def nis_degrees_of_freedom(manifest: dict) -> list[int]:
    """Chi-square degrees of freedom of each estimator's NIS: its number of measurements."""
    return [len(e["measurements"]) for e in manifest["bank"]]


def nominal_nis_threshold(df: int, window: int, period_s: float, false_alarms_per_hour: float,
                          n_tests: int = 1) -> float:
    """Windowed-mean NIS threshold of a consistent filter for a false-alarm rate per hour.

    Notes
    -----
    For a consistent filter the sum of ``window`` NIS values is chi-square with ``df * window``
    degrees of freedom; the test, evaluated every ``period_s``, is given the per-evaluation false
    alarm probability ``rate * period_s / 3600 / n_tests``.  A filter run with an inflated R (E3)
    has a smaller NIS, so this threshold is conservative for it: design it from data instead.
    """
    p = min(0.5, false_alarms_per_hour * period_s / 3600.0 / n_tests)
    return chi2_isf(p, df * window) / window


def parse_detectors(data: dict | None, manifest: dict, residuals, source: str = "<dict>"
                    ) -> DetectorConfig:
    """Validate a ``[detectors]`` table (None: the defaults) against the model's manifest.

    ``residuals`` is the bank configuration's :class:`~runtime.config.ResidualConfig` (its
    ``clear_s`` is every test's default, its thresholds the default ``scale`` of the normalised
    residual ``z = r / scale_p``; a designed configuration writes ``scale`` out, so redesigning the
    paper's thresholds does not rescale the CUSUM and GLR statistics).  A test's ``threshold`` is one number for all its columns
    or a table keyed by column (``FS1`` .. ``BM3``; ``NIS1`` .. ``NIS3``).
    """
    where = f"{source}: detectors"
    data = _keys(where, {} if data is None else data,
                 ("period_s", "combine", "nominal_false_alarms_per_hour", "scale", "cusum", "glr",
                  "nis"))
    scale = dict(residuals.threshold)
    for k, v in _keys(f"{where}.scale", data.get("scale", {}), tuple(scale)).items():
        scale[k] = _num(f"{where}.scale.{k}", v, positive=True)
    xdm = extended_dmatrix(manifest)
    pcols = xdm.columns[:xdm.n_parameter_columns]
    ncols = xdm.columns[xdm.n_parameter_columns:]
    period = _num(f"{where}.period_s", data.get("period_s", DEFAULTS["period_s"]), positive=True)
    if period < manifest["T"]:
        raise ConfigError(f"{where}.period_s: {period} s is shorter than the sample period "
                          f"T = {manifest['T']} s")
    rate = _num(f"{where}.nominal_false_alarms_per_hour",
                data.get("nominal_false_alarms_per_hour",
                         DEFAULTS["nominal_false_alarms_per_hour"]), positive=True)
    combine = data.get("combine", DEFAULTS["combine"])
    if (not isinstance(combine, list) or not combine
            or any(c not in TESTS for c in combine) or len(set(combine)) != len(combine)):
        raise ConfigError(f"{where}.combine: expected a list of distinct test names from "
                          f"{', '.join(TESTS)}; got {combine!r}")

    def thresholds(w, value, cols, default):
        out = np.array(default, dtype=float)
        if value is None:
            return out
        if isinstance(value, dict):
            for k, v in value.items():
                if k not in cols:
                    raise ConfigError(f"{w}.{k}: unknown column; expected one of {', '.join(cols)}")
                out[cols.index(k)] = _num(f"{w}.{k}", v, positive=True)
            return out
        return np.full(len(cols), _num(w, value, positive=True))

    def test(name, cols, allowed, default_thr):
        w = f"{where}.{name}"
        d = _keys(w, data.get(name, {}), ("threshold", "persistence_s", "clear_s") + allowed)
        dflt = DEFAULTS[name]
        drift = (_num(f"{w}.drift", d.get("drift", dflt.get("drift", 0.0)))
                 if "drift" in allowed else 0.0)
        win = (_num(f"{w}.window_s", d.get("window_s", dflt["window_s"]), positive=True)
               if "window_s" in allowed else 0.0)
        if "window_s" in allowed and win < period:
            raise ConfigError(f"{w}.window_s: {win} s is shorter than period_s = {period} s")
        thr_default = default_thr(win) if callable(default_thr) else default_thr
        return TestConfig(name, tuple(cols), thresholds(f"{w}.threshold", d.get("threshold"),
                                                        list(cols), thr_default),
                          _num(f"{w}.persistence_s", d.get("persistence_s", dflt["persistence_s"])),
                          _num(f"{w}.clear_s", d.get("clear_s", dflt.get("clear_s",
                                                                         residuals.clear_s))),
                          drift, win)

    dfs = nis_degrees_of_freedom(manifest)
    T = manifest["T"]

    def nis_default(win):
        w = max(1, int(round(win / T)))
        return [nominal_nis_threshold(df, w, period, rate, len(dfs)) for df in dfs]

    return DetectorConfig(
        period, tuple(combine),
        test("cusum", pcols, ("drift",), [DEFAULTS["cusum"]["threshold"]] * len(pcols)),
        test("glr", pcols, ("window_s",), [DEFAULTS["glr"]["threshold"]] * len(pcols)),
        test("nis", ncols, ("window_s",), nis_default),
        rate, source, scale)


# -- evaluating one run ---------------------------------------------------------------------------

def _t(x):
    return None if x is None else round(float(x), 9)


def _peaks(pre, post) -> dict:
    conv = (lambda a: [None if not np.isfinite(v) else float(v) for v in a])
    return {"pre": conv(pre), "post": conv(post)}


def evaluate_run(data, bank, detectors: DetectorConfig, fault_start: float | None) -> dict:
    """Every test's verdict on one run, and the peaks the ROC sweep and threshold design need.

    Parameters
    ----------
    data : runtime.study.StudyData
        What :func:`runtime.study.simulate` returned (histories time first, SI).
    bank : runtime.bank.Bank
    detectors : DetectorConfig
    fault_start : float or None
        Start of the fault, s (None for a fault-free run).

    Returns
    -------
    dict
        ``tests``: per test ``diagnosis``, ``alarm``, ``alarm_at_s``, ``settled_at_s``,
        ``first_flag_at_s``, ``detect_at_s`` (first time at or after the fault start with a flag
        up), ``false_alarm`` (a flag before the fault start, or at all in a fault-free run);
        ``peaks``: per test and column the persisted peak of the statistic before and from the
        fault start (:func:`persisted_peaks`), JSON-ready.
    """
    man = bank.manifest
    rc = bank.config.residuals
    states = man["states"]
    idx = [i for i, s in enumerate(states) if s["kind"] == "parameter"]
    nominal = np.array([states[i]["nominal"] for i in idx])
    scale = np.array([detectors.scale[states[i]["name"]] for i in idx])
    xdm = extended_dmatrix(man)
    dm = xdm.base
    n_e, n_p = len(dm.estimators), len(dm.parameters)
    n_pc = n_p * n_e
    t = data.t
    n_t = len(t)
    dt = data.decimate * bank.T
    ev = data.evaluation
    valid = np.ones((n_t, n_e), dtype=bool)
    for e in range(n_e):
        if data.status[e]:
            valid[t >= data.diverged_k[e] * bank.T - 0.5 * bank.T, e] = False
    invalid = bool((~valid).any())
    k_warm = int(np.searchsorted(t, t[0] + rc.warmup_s, side="left")) if n_t else 0
    start = fault_start if fault_start is not None else math.inf
    split = int(np.searchsorted(t, start, side="left"))

    def residuals(est):
        """(n, n_p * n_e) residual r in D-matrix column order (column p * n_e + e)."""
        out = np.empty((len(est), n_pc))
        for p in range(n_p):
            out[:, p * n_e:(p + 1) * n_e] = est[:, :, idx[p]] / nominal[p] - 1.0
        return out

    def mask(stat, kw, ok_cols):
        stat[:kw] = -np.inf
        if ok_cols is not None:
            stat[~ok_cols] = -np.inf
        return stat

    def col_valid(v):
        return None if not invalid else np.tile(v, n_p)

    def first_after(tt, fl, sp):
        hit = np.flatnonzero(fl[sp:].any(axis=1))
        return _t(tt[sp + hit[0]]) if hit.size else None

    out_tests, out_peaks = {}, {}
    # the paper's test: the run's own evaluation; peaks of |r| at the stored rate (the exact
    # boundary of its flags: |r| > threshold held for persistence_s)
    r_full = residuals(data.estimates)
    with np.errstate(invalid="ignore"):
        stat = np.abs(r_full)
    stat[np.isnan(stat)] = -np.inf
    stat = mask(stat, k_warm, col_valid(valid))
    n_on = max(1, int(round(rc.persistence_s / dt)))
    out_peaks["threshold"] = _peaks(*persisted_peaks(stat, n_on, split))
    out_tests["threshold"] = {
        "diagnosis": ev.diagnosis, "alarm": ev.first_alarm, "alarm_at_s": _t(ev.first_alarm_at),
        "settled_at_s": _t(ev.settled_at), "first_flag_at_s": _t(ev.first_flag_at),
        "detect_at_s": first_after(ev.t, ev.flags, split),
        "false_alarm": bool(ev.flags[:split].any())}

    # the other tests on the detector grid (every d-th stored sample)
    d = max(1, int(round(detectors.period_s / dt)))
    tg = t[::d]
    n_g = len(tg)
    dtg = d * dt
    kw = -(-k_warm // d)                                   # first grid sample after warm-up
    split_g = int(np.searchsorted(tg, start, side="left"))
    n_settle = max(1, int(round(rc.settle_s / dtg)))
    validg = valid[::d]
    okg = col_valid(validg)
    zg = residuals(data.estimates[::d]) / np.repeat(scale, n_e)
    zg[~np.isfinite(zg)] = 0.0
    if okg is not None:
        zg[~okg] = 0.0
    stats = {"cusum": cusum(zg, detectors.cusum.drift, dtg, kw),
             "glr": glr_mean_shift(zg, max(1, int(round(detectors.glr.window_s / dtg))), dtg, kw),
             "nis": windowed_mean(data.nis, max(1, int(round(detectors.nis.window_s / dt))))[::d]}
    oks = {"cusum": okg, "glr": okg, "nis": None if not invalid else validg}
    flags = {"threshold": ev.flags[::d]}
    for name in ("cusum", "glr", "nis"):
        cfg = detectors.test(name)
        s = stats[name]
        s[np.isnan(s)] = -np.inf
        s = mask(s, kw, oks[name])
        n_on = max(1, int(round(cfg.persistence_s / dtg)))
        n_off = max(1, int(round(cfg.clear_s / dtg)))
        out_peaks[name] = _peaks(*persisted_peaks(s, n_on, split_g))
        raw = s > cfg.threshold[None, :]
        flags[name] = np.stack([persist(raw[:, j], n_on, n_off) for j in range(raw.shape[1])],
                               axis=1)
    full = {}
    for name in PARAMETER_TESTS:
        full[name] = np.hstack([flags[name], np.zeros((n_g, n_e), dtype=bool)])
    full["nis"] = np.hstack([np.zeros((n_g, n_pc), dtype=bool), flags["nis"]])
    full["combined"] = np.logical_or.reduce([full[c] for c in detectors.combine])
    for name in ("cusum", "glr", "nis", "combined"):
        cols = xdm.mask([name] if name != "combined" else detectors.combine)
        fl = full[name]
        v = settle(tg, fl, lambda row, m=cols: isolate_columns(xdm, row, m), n_settle, invalid)
        out_tests[name] = {
            "diagnosis": v["diagnosis"], "alarm": v["alarm"], "alarm_at_s": _t(v["alarm_at"]),
            "settled_at_s": _t(v["settled_at"]), "first_flag_at_s": _t(v["first_flag_at"]),
            "detect_at_s": first_after(tg, fl, split_g), "false_alarm": bool(fl[:split_g].any())}
    return {"tests": out_tests, "peaks": out_peaks,
            "invalid_estimators": [dm.estimators[e] for e in range(n_e) if not valid[:, e].all()]}


# -- threshold design ----------------------------------------------------------------------------

def exceedances(peaks, h: float) -> int:
    """Number of stretches whose persisted peak exceeds ``h`` (None = no complete window)."""
    return sum(1 for p in peaks if p is not None and p > h)


def tail_fit(peaks, hours: float, tail: float = 0.1, min_tail: int = 5) -> dict | None:
    """Peaks-over-threshold fit with an exponential tail: ``rate(h) = n_u / hours exp(-(h - u) /
    mean_excess)`` above ``u``, the ``k``-th largest peak (``k`` = ``tail`` of them, at least
    ``min_tail``).  None when fewer than ``min_tail`` peaks stand out above ``u``."""
    vals = np.sort(np.array([p for p in peaks if p is not None], dtype=float))[::-1]
    n = len(vals)
    if n < 2 or hours <= 0:
        return None
    k = min(n - 1, max(min_tail, int(math.ceil(tail * n))))
    u = float(vals[k])
    exc = vals[:k][vals[:k] > u] - u
    if exc.size < min_tail or not float(exc.mean()) > 0:
        return None
    return {"u": u, "mean_excess": float(exc.mean()), "n_u": int(exc.size), "hours": hours}


def predicted_rate(peaks, hours: float, fit: dict | None, h: float) -> float:
    """False alarms per hour of a flag at threshold ``h``: empirical up to the fitted tail's
    start, the tail model above it (no better than the data allow: never below zero events)."""
    count = exceedances(peaks, h)
    if fit is None or h <= fit["u"]:
        return count / hours
    return fit["n_u"] / hours * math.exp(-(h - fit["u"]) / fit["mean_excess"])


def design_threshold(peaks, hours: float, target_per_hour: float, fallback: float = 0.0,
                     tail: float = 0.1, min_tail: int = 5) -> dict:
    """Pick the threshold of one flag for a target false-alarm rate from fault-free stretches.

    Parameters
    ----------
    peaks : sequence of float or None
        Per fault-free stretch, the persisted peak of the statistic (None: too short).
    hours : float
        Their total duration, hours.
    target_per_hour : float
        False alarms per hour allowed for this flag.
    fallback : float
        The threshold kept (if above every peak) when the tail cannot be fitted.
    tail, min_tail
        See :func:`tail_fit`.

    Returns
    -------
    dict
        ``threshold`` and ``method``: ``empirical`` when the target is within what the data
        resolve (at least one exceedance allowed in ``hours``); ``tail`` when it is extrapolated
        with :func:`tail_fit`; ``insufficient`` when no tail can be fitted (fewer than
        ``min_tail`` stretches show activity; then the larger of ``fallback`` and the largest
        peak).  Also the empirical rate at the threshold, its 95 % upper bound and the fit.

    Notes
    -----
    ``N`` stretches totalling ``H`` hours resolve rates down to about ``1 / H``; a lower target
    can only be met by extrapolating the tail of the peak distribution, which ``method`` says.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> d = design_threshold(list(rng.exponential(1.0, 4000)), 4000.0, 0.01)
    >>> d["method"], round(d["threshold"], 1)          # exp(-h) = 0.01: h = 4.6
    ('empirical', 4.6)
    """
    vals = sorted((float(p) for p in peaks if p is not None), reverse=True)
    n = len(vals)
    if n == 0 or hours <= 0:
        raise ValueError("design_threshold: no fault-free stretch to design from")
    allowed = target_per_hour * hours                 # exceedances the target allows here
    fit = tail_fit(vals, hours, tail, min_tail)
    if allowed >= 1.0:
        h = vals[min(int(math.floor(allowed)), n - 1)]
        method = "empirical"
    elif fit is None:
        h = max(vals[0], fallback)
        method = "insufficient"
    else:
        h = max(fit["u"] + fit["mean_excess"] * math.log(fit["n_u"] / hours / target_per_hour),
                vals[0])
        method = "tail"
    count = exceedances(vals, h)
    return {"threshold": h, "method": method, "stretches": n, "hours": hours,
            "empirical_per_hour": count / hours, "upper95_per_hour": poisson_upper(count, hours),
            "fit": fit}


def design_detectors(columns: dict[str, tuple[str, ...]], peaks: dict[str, list[list]],
                     hours: float, target_per_hour: float,
                     current: dict[str, np.ndarray] | None = None) -> dict:
    """Design every test's per-column thresholds; a test's rate is shared equally by its columns.

    ``peaks[test]`` lists, per fault-free stretch, the per-column persisted peaks; ``current``
    the thresholds in use (the fallback where the data cannot support a design, and where the
    predicted rate ``predicted_per_hour_in_use`` is evaluated).
    """
    out = {}
    for test, cols in columns.items():
        per = target_per_hour / len(cols)
        out[test] = {}
        for j, c in enumerate(cols):
            pk = [p[j] for p in peaks[test]]
            fb = float(current[test][j]) if current else 0.0
            d = design_threshold(pk, hours, per, fb)
            if current:
                d["predicted_per_hour_in_use"] = predicted_rate(pk, hours, d["fit"], fb)
            out[test][c] = d
    return out
