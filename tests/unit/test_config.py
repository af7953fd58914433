"""Bank configuration: the shipped defaults load into the right arrays, and every malformed input
is refused with a message that names the field."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from runtime.io.config import load_config, parse_config
from modelgen.models import TUNING_DIR
from runtime.errors import ConfigError
from runtime.contract.loader import load_manifest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@pytest.fixture(scope="module")
def manifest():
    return load_manifest("eha")


def _expected_arrays(data: dict, manifest: dict):
    """q, r, p0, z0 of every estimator, computed here from the documented meaning of the keys."""
    states = manifest["states"]
    meas = manifest["measurements"]
    T = manifest["T"]
    filt = data.get("filter", {})
    out = []
    for est in manifest["bank"]:
        own = filt.get(est["name"], {})

        def pick(key, name, default):
            return own.get(key, {}).get(name, filt.get(key, {}).get(name, default))

        q = np.array([pick("q_rate", s["name"], 0.0) ** 2 * T for s in states])
        p0 = np.diag([pick("p0_std", s["name"], 1.0) ** 2 for s in states])
        r = np.array([(pick("r_std", m["name"], m["noise_std"]) / m["scale"]) ** 2 for m in meas])
        x0 = [pick("x0", s["name"], s["nominal"] if s["kind"] == "parameter" else 0.0)
              for s in states]
        z0 = np.array(x0) / np.array([s["scale"] for s in states])
        out.append((q, r, p0, z0))
    return out


@pytest.mark.parametrize("model", ["eha", "eha_linear"])
def test_shipped_defaults_load(model):
    manifest = load_manifest(model)
    path = TUNING_DIR / f"{model}.toml"
    assert path.is_file(), f"no declared tuning {path}"
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    assert manifest["default_config"] == data          # the declaration, written into the manifest
    cfg = load_config(manifest)
    assert cfg.model == model and cfg.source == f"declared tuning of {model}"
    n_est, n_x, n_y = (manifest["dims"][k] for k in ("n_est", "n_x", "n_y"))
    assert cfg.q.shape == (n_est, n_x) and cfg.r.shape == (n_est, n_y)
    assert cfg.p0.shape == (n_est, n_x, n_x) and cfg.z0.shape == (n_est, n_x)
    for e, (q, r, p0, z0) in enumerate(_expected_arrays(data, manifest)):
        np.testing.assert_allclose(cfg.q[e], q, rtol=1e-15)
        np.testing.assert_allclose(cfg.r[e], r, rtol=1e-15)
        np.testing.assert_allclose(cfg.p0[e], p0, rtol=1e-15)
        np.testing.assert_allclose(cfg.z0[e], z0, rtol=1e-15)
    # estimators start at the nominal parameters, states at 0 (in scaled units: 1 and 0)
    np.testing.assert_allclose(cfg.z0[:, 3:], 1.0, rtol=1e-15)
    # parameter bounds: the manifest's multiples of nominal; the plant states unbounded
    for i, s in enumerate(manifest["states"]):
        if s["kind"] == "parameter":
            assert cfg.lo[i] == pytest.approx(s["bounds"][0] * s["nominal"] / s["scale"], rel=1e-15)
            assert cfg.hi[i] == pytest.approx(s["bounds"][1] * s["nominal"] / s["scale"], rel=1e-15)
        else:
            assert cfg.lo[i] <= -1e300 and cfg.hi[i] >= 1e300
    res = data.get("residuals", {})
    thr = res.get("threshold", {})
    assert cfg.residuals.threshold == {"Ksd": thr.get("Ksd", 0.3), "beta": thr.get("beta", 0.3)}
    for key, default in (("persistence_s", 0.005), ("settle_s", 0.02), ("clear_s", 0.005),
                         ("warmup_s", 0.03)):
        assert getattr(cfg.residuals, key) == res.get(key, default), key


def test_empty_dict_gives_documented_defaults(manifest):
    cfg = parse_config({}, manifest)
    n_x = manifest["dims"]["n_x"]
    np.testing.assert_array_equal(cfg.q, 0.0)
    np.testing.assert_array_equal(cfg.p0, np.broadcast_to(np.eye(n_x), cfg.p0.shape))
    sensor_var = [(m["noise_std"] / m["scale"]) ** 2 for m in manifest["measurements"]]
    np.testing.assert_allclose(cfg.r, np.broadcast_to(sensor_var, cfg.r.shape), rtol=1e-15)
    assert cfg.residuals.threshold == {"Ksd": 0.3, "beta": 0.3}
    assert cfg.residuals.persistence_s == 0.005


def test_per_estimator_override_changes_only_that_estimator(manifest):
    cfg = parse_config({"filter": {"q_rate": {"x": 2.0}, "E2": {"q_rate": {"x": 3.0},
                                                                 "r_std": {"x": 1e-4}}}}, manifest)
    T = manifest["T"]
    np.testing.assert_allclose(cfg.q[:, 0], [4 * T, 9 * T, 4 * T], rtol=1e-15)
    np.testing.assert_allclose(cfg.r[:, 0], [(20e-6 / 1e-3) ** 2, (1e-4 / 1e-3) ** 2,
                                             (20e-6 / 1e-3) ** 2], rtol=1e-12)
    cfg = parse_config({"filter": {"x0": {"beta": 0.5 * 686465500.0, "x": 1e-3}}}, manifest)
    np.testing.assert_allclose(cfg.z0[:, 4], 0.5, rtol=1e-7)
    np.testing.assert_allclose(cfg.z0[:, 0], 1.0, rtol=1e-15)


@pytest.mark.parametrize("data, names", [
    ({"filtr": {}}, ["'filtr'", "filter"]),
    ({"filter": {"q_rat": {}}}, ["filter.q_rat", "q_rate"]),
    ({"filter": {"q_rate": {"xx": 1.0}}}, ["filter.q_rate.xx", "Ksd"]),
    ({"filter": {"E4": {}}}, ["filter.E4", "E1"]),
    ({"filter": {"E1": {"q": {}}}}, ["filter.E1.q", "q_rate"]),
    ({"filter": {"p0_std": {"x": -0.1}}}, ["filter.p0_std.x", "-0.1"]),
    ({"filter": {"q_rate": {"v": -1}}}, ["filter.q_rate.v", "-1"]),
    ({"filter": {"r_std": {"pm": -5.0}}}, ["filter.r_std.pm", "-5.0"]),
    ({"filter": {"E3": {"r_std": {"pm": -5.0}}}}, ["filter.E3.r_std.pm"]),
    ({"filter": {"p0_std": {"Ksd": 0.0}}}, ["filter.p0_std", "positive"]),
    ({"filter": {"r_std": {"x": 0}}}, ["filter.r_std", "positive"]),
    ({"filter": {"q_rate": {"x": "big"}}}, ["filter.q_rate.x", "'big'"]),
    ({"filter": {"q_rate": {"x": True}}}, ["filter.q_rate.x", "number"]),
    ({"filter": {"q_rate": {"x": float("nan")}}}, ["filter.q_rate.x", "finite"]),
    ({"filter": {"q_rate": 1.0}}, ["filter.q_rate", "table"]),
    ({"model": "eha_linear"}, ["model", "'eha_linear'", "'eha'"]),
    ({"residuals": {"persistance_s": 0.01}}, ["residuals.persistance_s", "persistence_s"]),
    ({"residuals": {"threshold": {"Kds": 0.3}}}, ["residuals.threshold.Kds", "Ksd"]),
    ({"residuals": {"threshold": {"beta": 0.0}}}, ["residuals.threshold.beta", "positive"]),
    ({"residuals": {"settle_s": -1.0}}, ["residuals.settle_s"]),
    ({"residuals": {"warmup_s": "long"}}, ["residuals.warmup_s", "'long'"]),
])
def test_errors_name_the_field(manifest, data, names):
    with pytest.raises(ConfigError) as err:
        parse_config(data, manifest, source="cfg.toml")
    msg = str(err.value)
    for name in names:
        assert name in msg, f"{name!r} not in the message {msg!r}"


@pytest.mark.parametrize("data", [
    {"filtr": {}},
    {"filter": {"q_rate": {"xx": 1.0}}},
    {"filter": {"E1": {"p0_std": {"x": -1.0}}}},
    {"model": "eha_linear"},
    {"residuals": {"threshold": {"beta": -1.0}}},
    {"filter": {"q_rate": 1.0}},
    {"filter": {"E2": {"r_std": [1.0]}}},
])
def test_errors_name_the_source(manifest, data):
    with pytest.raises(ConfigError) as err:
        parse_config(data, manifest, source="cfg.toml")
    assert str(err.value).startswith("cfg.toml: "), str(err.value)


def test_config_files_with_bad_toml_name_the_file(manifest, tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("  \n")
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter\nx = 1\n")
    for path, what in ((empty, "empty"), (bad, "not valid TOML"),
                       (tmp_path / "none.toml", "no such file")):
        with pytest.raises(ConfigError) as err:
            load_config(manifest, path)
        assert str(path) in str(err.value) and what in str(err.value)
    good = tmp_path / "good.toml"
    good.write_text('model = "eha"\n[filter.q_rate]\nbeta = 2.0\n')
    cfg = load_config(manifest, good)
    assert cfg.source == str(good)
    np.testing.assert_allclose(cfg.q[:, 4], 4.0 * manifest["T"], rtol=1e-15)
