"""The bank configuration: filter tuning and residual thresholds, read from TOML.

Filter tuning is expressed in the scaled coordinates the manifest declares (for the EHA: x in
mm, v in 0.1 m/s, Pm in MPa, Ksd and beta as multiples of nominal), where every number is O(1):

``q_rate``   std of each scaled state's random walk per sqrt(second); per-step variance q^2 T.
``p0_std``   initial std of each scaled state.
``r_std``    measurement noise std per sample in SI (default: the manifest's sensor noise).
``x0``       initial estimate in SI (default 0 for states, nominal for parameters).

Any of these may be overridden per estimator in ``[filter.E1]`` style tables.  The residual
section sets the thresholds on ``|estimate / nominal - 1|``, the persistence a flag needs, the
time a diagnosis must hold to settle, and the warm-up after start-up during which the filters
converge and no flag is raised.  ``recover_s`` is the clean data (every input and the
estimator's own measurements finite, in a row) after which a diverged estimator re-initialises
(its parameters at their nominal) and rejoins after a new warm-up (0: never).
``informed_fraction``: while the inputs do not excite the plant the flags hold, except a flag
whose estimate the filter still knows to better than this fraction of its threshold (its std,
from the covariance): a parameter that stays identifiable at the operating point (a spring's
stiffness under a held load) is reassessed (0: every flag holds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ehafdd import validate

from ..errors import ConfigError, shown
from .tomlio import read_toml

FILTER_KEYS = ("q_rate", "p0_std", "r_std", "x0")


@dataclass(frozen=True)
class ResidualConfig:
    """Thresholds (relative deviation from nominal) per parameter, persistence and settling."""

    threshold: dict[str, float]
    persistence_s: float = 0.005
    settle_s: float = 0.02
    clear_s: float = 0.005
    warmup_s: float = 0.03
    dropout_s: float = 0.01
    nis_window_s: float = 0.005
    nis_factor: float = 10.0
    nis_duration_s: float = 0.02
    excitation_window_s: float = 0.2
    excitation_factor: float = 5.0
    recover_s: float = 0.02
    informed_fraction: float = 0.1
    per_estimator: dict[str, dict[str, float]] = field(default_factory=dict)
    # parameter -> estimator -> threshold, where a file gives a table per estimator
    # (``inf``: that estimator raises no flag for the parameter); ``threshold`` then holds the
    # smallest finite one (the scale the other tests normalise by)

    quiet: dict[str, tuple[str, ...]] = field(default_factory=dict)
    # parameter -> estimators that may stay quiet on its process fault (they cannot follow the
    # parameter on the filter's time scale); see runtime.fdi.diagnosis.quiet

    def quiet_mask(self, parameters, estimators) -> np.ndarray:
        """(n_params * n_est,) bool in D-matrix column order: the quiet (parameter, estimator)
        pairs of ``residuals.quiet``."""
        return np.array([[e in self.quiet.get(p, ()) for e in estimators] for p in parameters],
                        dtype=bool).reshape(-1)

    def threshold_matrix(self, parameters, estimators) -> np.ndarray:
        """(n_params, n_est) thresholds on ``|theta / nominal - 1|`` (``inf``: no flag)."""
        return np.array([[self.per_estimator.get(p, {}).get(e, self.threshold[p])
                          for e in estimators] for p in parameters], dtype=float)

    def active_flags(self, parameters, estimators) -> np.ndarray:
        """(n_params * n_est,) bool in D-matrix column order: the flags this bank raises."""
        return np.isfinite(self.threshold_matrix(parameters, estimators)).reshape(-1)


@dataclass(frozen=True)
class BankConfig:
    """Per-estimator arrays ready for the C bank (scaled units), plus residual settings."""

    model: str
    q: np.ndarray        # (n_est, n_x) per-step variances, scaled
    r: np.ndarray        # (n_est, n_y) variances, scaled
    p0: np.ndarray       # (n_est, n_x, n_x) scaled
    z0: np.ndarray       # (n_est, n_x) scaled
    lo: np.ndarray       # (n_x,) scaled bounds
    hi: np.ndarray       # (n_x,)
    residuals: ResidualConfig
    r_std: np.ndarray    # (n_est, n_y) measurement noise std, SI
    source: str = "defaults"
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    flags_off: tuple[str, ...] = ()   # flags (``<flag><k>``, e.g. ``BM3``) switched off (inf)

    def with_r_std(self, r_std: dict[str, float], manifest: dict) -> "BankConfig":
        """This configuration with the measurement noise of some channels replaced.

        Parameters
        ----------
        r_std : dict
            Measurement name -> noise std (SI) for every estimator; the others are kept.
        manifest : dict
            The bank's manifest (measurement order and scales).
        """
        r = self.r.copy()
        for j, m in enumerate(manifest["measurements"]):
            if m["name"] in r_std:
                r[:, j] = (r_std[m["name"]] / m["scale"]) ** 2
        scale = np.array([m["scale"] for m in manifest["measurements"]])
        return replace(self, r=r, r_std=np.sqrt(r) * scale)

    def as_arrays(self) -> dict:
        """The tuning as plain arrays, the form modelgen's analyses take (``p0`` as variances on
        the diagonal, ``r_std`` in SI), so that a configuration file is parsed by this module
        only: the CLI validates a user's file here and hands the arrays to modelgen."""
        return {"q": self.q.copy(), "p0": np.array([np.diag(p) for p in self.p0]),
                "z0": self.z0.copy(), "r_std": self.r_std.copy(), "lo": self.lo.copy(),
                "hi": self.hi.copy(), "threshold": dict(self.residuals.threshold),
                "flags_off": list(self.flags_off),
                "threshold_per_estimator": {p: dict(t) for p, t in
                                            self.residuals.per_estimator.items()},
                "source": self.source}




def _number(where: str, value, positive=True) -> float:
    """A finite number (``positive``: >= 0): :func:`ehafdd.validate.number`."""
    return validate.number(where, value, ConfigError, nonneg=positive)


def _fraction(where: str, value) -> float:
    v = _number(where, value)
    if v >= 1:
        raise ConfigError(f"{where}: expected a number in [0, 1), got {shown(value)}")
    return v


def _table(where: str, value) -> dict:
    """A table: :func:`ehafdd.validate.table`."""
    return validate.table(where, value, ConfigError)


def _vector(where, table, names, default, positive=True):
    out = np.array(default, dtype=float)
    for key, val in table.items():
        if key not in names:
            raise ConfigError(f"{where}.{key}: unknown name; expected one of {', '.join(names)}")
        out[names.index(key)] = _number(f"{where}.{key}", val, positive)
    return out


def parse_config(data: dict, manifest: dict, source: str = "<dict>") -> BankConfig:
    """Validate a configuration dict against the model's manifest and build the arrays."""
    data = _table(source, data)
    model = manifest["model"]
    allowed = {"model", "filter", "residuals", "detectors"}   # detectors: read by campaigns
    for key in data:
        if key not in allowed:
            raise ConfigError(f"{source}: unknown key {key!r}; expected {', '.join(sorted(allowed))}")
    if data.get("model", model) != model:
        raise ConfigError(f"{source}: model: this configuration is for {data['model']!r}, the bank "
                          f"is {model!r}; pass a configuration for {model!r}")
    states = manifest["states"]
    names_x = [s["name"] for s in states]
    names_y = [m["name"] for m in manifest["measurements"]]
    scale_x = np.array([s["scale"] for s in states])
    T = manifest["T"]
    est_names = [e["name"] for e in manifest["bank"]]
    filt = _table(f"{source}: filter", data.get("filter", {}))
    for key in filt:
        if key not in FILTER_KEYS and key not in est_names:
            raise ConfigError(f"{source}: filter.{key}: unknown key; expected "
                              f"{', '.join(FILTER_KEYS)} or an estimator table ({', '.join(est_names)})")
    n_est, n_x, n_y = len(est_names), len(names_x), len(names_y)
    q = np.zeros((n_est, n_x))
    r = np.zeros((n_est, n_y))
    p0 = np.zeros((n_est, n_x, n_x))
    z0 = np.zeros((n_est, n_x))
    x0_default = np.array([s.get("nominal", 0.0) if s["kind"] == "parameter" else 0.0 for s in states])
    for e, name in enumerate(est_names):
        over = _table(f"{source}: filter.{name}", filt.get(name, {}))
        for key in over:
            if key not in FILTER_KEYS:
                raise ConfigError(f"{source}: filter.{name}.{key}: unknown key; expected "
                                  f"{', '.join(FILTER_KEYS)}")

        def merged(key, names, default, positive=True):
            base = _vector(f"{source}: filter.{key}", _table(f"{source}: filter.{key}", filt.get(key, {})),
                           names, default, positive)
            return _vector(f"{source}: filter.{name}.{key}",
                           _table(f"{source}: filter.{name}.{key}", over.get(key, {})), names, base, positive)

        q_rate = merged("q_rate", names_x, np.zeros(n_x))
        q[e] = q_rate ** 2 * T
        p0_std = merged("p0_std", names_x, np.ones(n_x))
        if np.any(p0_std <= 0):
            raise ConfigError(f"{source}: filter.p0_std: every initial std must be positive")
        p0[e] = np.diag(p0_std ** 2)
        r_std = merged("r_std", names_y, [m["noise_std"] for m in manifest["measurements"]])
        if np.any(r_std <= 0):
            raise ConfigError(f"{source}: filter.r_std: every measurement std must be positive")
        r[e] = (r_std / np.array([m["scale"] for m in manifest["measurements"]])) ** 2
        z0[e] = merged("x0", names_x, x0_default, positive=False) / scale_x
    lo = np.full(n_x, -1e300)
    hi = np.full(n_x, 1e300)
    for i, s in enumerate(states):
        if s["kind"] == "parameter":
            lo[i] = s["bounds"][0] * s["nominal"] / s["scale"]
            hi[i] = min(s["bounds"][1] * s["nominal"] / s["scale"], 1e300)
    res = _table(f"{source}: residuals", data.get("residuals", {}))
    params = [s for s in states if s["kind"] == "parameter"]
    thr_default = {s["name"]: 0.3 for s in params}
    known = {"threshold", "persistence_s", "settle_s", "clear_s", "warmup_s", "dropout_s",
             "nis_window_s", "nis_factor", "nis_duration_s", "excitation_window_s",
             "excitation_factor", "recover_s", "informed_fraction", "quiet"}
    for key in res:
        if key not in known:
            raise ConfigError(f"{source}: residuals.{key}: unknown key; expected "
                              f"{', '.join(sorted(known))}")
    thr = dict(thr_default)
    per_est: dict[str, dict[str, float]] = {}
    for key, val in _table(f"{source}: residuals.threshold", res.get("threshold", {})).items():
        if key not in thr:
            raise ConfigError(f"{source}: residuals.threshold.{key}: unknown parameter; expected "
                              f"{', '.join(thr)}")
        if isinstance(val, dict):                  # one threshold per estimator
            w = f"{source}: residuals.threshold.{key}"
            missing = [e for e in est_names if e not in val]
            extra = [e for e in val if e not in est_names]
            if missing or extra:
                raise ConfigError(f"{w}: expected one threshold per estimator "
                                  f"({', '.join(est_names)}; inf: no flag), "
                                  + (f"missing {', '.join(missing)}" if missing else
                                     f"unknown {', '.join(map(str, extra))}"))
            per_est[key] = {}
            for e in est_names:
                v = val[e]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                    raise ConfigError(f"{w}.{e}: expected a positive number or inf (no flag), "
                                      f"got {shown(v)}")
                per_est[key][e] = float(v)
            finite = [v for v in per_est[key].values() if math.isfinite(v)]
            thr[key] = min(finite) if finite else thr[key]
            continue
        thr[key] = _number(f"{source}: residuals.threshold.{key}", val)
        if thr[key] <= 0:
            raise ConfigError(f"{source}: residuals.threshold.{key}: must be positive")
    quiet_of: dict[str, tuple[str, ...]] = {}
    for key, val in _table(f"{source}: residuals.quiet", res.get("quiet", {})).items():
        w = f"{source}: residuals.quiet.{key}"
        if key not in thr:
            raise ConfigError(f"{w}: unknown parameter; expected {', '.join(thr)}")
        if not isinstance(val, list) or not all(isinstance(e, str) for e in val):
            raise ConfigError(f"{w}: expected a list of estimator names (e.g. [\"E3\"]), got "
                              f"{shown(val)}")
        extra = [e for e in val if e not in est_names]
        if extra:
            raise ConfigError(f"{w}: unknown estimator {', '.join(extra)}; expected some of "
                              f"{', '.join(est_names)}")
        quiet_of[key] = tuple(e for e in est_names if e in val)
    rc = ResidualConfig(
        threshold=thr,
        persistence_s=_number(f"{source}: residuals.persistence_s", res.get("persistence_s", 0.005)),
        settle_s=_number(f"{source}: residuals.settle_s", res.get("settle_s", 0.02)),
        clear_s=_number(f"{source}: residuals.clear_s", res.get("clear_s", 0.005)),
        warmup_s=_number(f"{source}: residuals.warmup_s", res.get("warmup_s", 0.03)),
        dropout_s=_number(f"{source}: residuals.dropout_s", res.get("dropout_s", 0.01)),
        nis_window_s=_number(f"{source}: residuals.nis_window_s", res.get("nis_window_s", 0.005)),
        nis_factor=_number(f"{source}: residuals.nis_factor", res.get("nis_factor", 10.0)),
        nis_duration_s=_number(f"{source}: residuals.nis_duration_s", res.get("nis_duration_s", 0.02)),
        excitation_window_s=_number(f"{source}: residuals.excitation_window_s",
                                    res.get("excitation_window_s", 0.2)),
        excitation_factor=_number(f"{source}: residuals.excitation_factor",
                                  res.get("excitation_factor", 5.0)),
        recover_s=_number(f"{source}: residuals.recover_s (s of clean data before a diverged "
                          "estimator re-initialises; 0: never)", res.get("recover_s", 0.02)),
        informed_fraction=_fraction(f"{source}: residuals.informed_fraction (a flag is "
                                    "reassessed without excitation while its estimate's std is "
                                    "below this fraction of its threshold; 0: never)",
                                    res.get("informed_fraction", 0.1)),
        per_estimator=per_est,
        quiet=quiet_of,
    )
    if quiet_of:                                  # the process rows left must still isolate
        from ..fdi.diagnosis import dmatrix_from_manifest, quiet
        try:
            quiet(dmatrix_from_manifest(manifest),
                  rc.quiet_mask([s["name"] for s in params], est_names))
        except ValueError as exc:
            raise ConfigError(f"{source}: residuals.quiet: {exc}") from None
    if per_est:                                   # the flags left must still isolate the faults
        from ..fdi.diagnosis import dmatrix_from_manifest, restrict
        try:
            restrict(dmatrix_from_manifest(manifest),
                     rc.active_flags([s["name"] for s in params], est_names))
        except ValueError as exc:
            raise ConfigError(f"{source}: residuals.threshold: {exc}") from None
    if per_est and quiet_of:                      # both, as the bank and the export apply them
        from ..fdi.diagnosis import dmatrix_from_manifest, quiet, restrict
        names = [s["name"] for s in params]
        try:
            restrict(quiet(dmatrix_from_manifest(manifest), rc.quiet_mask(names, est_names)),
                     rc.active_flags(names, est_names))
        except ValueError as exc:
            raise ConfigError(f"{source}: residuals.threshold with residuals.quiet: "
                              f"{exc}") from None
    r_std_si = np.sqrt(r) * np.array([m["scale"] for m in manifest["measurements"]])
    on = rc.active_flags([s["name"] for s in params], est_names)
    flags = [f"{s['flag']}{k + 1}" for s in params for k in range(len(est_names))]
    off = tuple(f for f, a in zip(flags, on) if not a)
    return BankConfig(model, q, r, p0, z0, lo, hi, rc, r_std_si, source, data, off)


def load_config(manifest: dict, path: str | Path | None = None) -> BankConfig:
    """Load the bank configuration: ``path`` if given, else the tuning declared beside the model
    (the manifest's ``default_config``, validated here like any file)."""
    if path is None:
        return parse_config(manifest.get("default_config") or {}, manifest,
                            f"declared tuning of {manifest['model']}")
    return parse_config(read_toml(path, ConfigError), manifest, str(path))
