"""The ``[detectors]`` table of a bank configuration: the residual tests beyond the paper's.

Validated against the model's manifest like the rest of the configuration (an error names the
field and what was expected); missing values take :data:`DEFAULTS`, the NIS thresholds the
chi-square threshold of a consistent filter for the nominal false-alarm rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdd import validate

from ehafdd.contract import samples

from ..errors import ConfigError
from ..fdi.design import nominal_nis_threshold
from ..fdi.diagnosis import extended_dmatrix

TESTS = ("threshold", "cusum", "glr", "nis")
PARAMETER_TESTS = ("threshold", "cusum", "glr")
ALL_TESTS = TESTS + ("combined",)
TEST_TITLES = {"threshold": "bank threshold", "cusum": "CUSUM", "glr": "windowed GLR",
               "nis": "NIS chi-square", "combined": "combined"}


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
        """The settings of the test ``name`` (``cusum``, ``glr`` or ``nis``)."""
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
    """A finite number >= 0 (``positive``: > 0): :func:`ehafdd.validate.number`."""
    return validate.number(where, value, ConfigError, positive=positive, nonneg=True)


def _keys(where: str, table, allowed) -> dict:
    """A table with keys among ``allowed``: :func:`ehafdd.validate.table`."""
    return validate.table(where, table, ConfigError, allowed)


def nis_degrees_of_freedom(manifest: dict) -> list[int]:
    """Chi-square degrees of freedom of each estimator's NIS: its number of measurements."""
    return [len(e["measurements"]) for e in manifest["bank"]]


def parse_detectors(data: dict | None, manifest: dict, residuals, source: str = "<dict>"
                    ) -> DetectorConfig:
    """Validate a ``[detectors]`` table (None: the defaults) against the model's manifest.

    ``residuals`` is the bank configuration's :class:`~runtime.io.config.ResidualConfig` (its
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
        w = samples(win, T, 1)
        return [nominal_nis_threshold(df, w, period, rate, len(dfs)) for df in dfs]

    return DetectorConfig(
        period, tuple(combine),
        test("cusum", pcols, ("drift",), [DEFAULTS["cusum"]["threshold"]] * len(pcols)),
        test("glr", pcols, ("window_s",), [DEFAULTS["glr"]["threshold"]] * len(pcols)),
        test("nis", ncols, ("window_s",), nis_default),
        rate, source, scale)
