"""The bank's declared tuning is read twice -- by the runtime from the manifest (the one parser of
bank configuration files, ``runtime/io/config.py``) and by modelgen's analyses from the spec
(``filter_tuning``) -- and both readings give the same arrays, for every shipped model, a model
file of one's own and a tuning written by ``ehafdd tune``; and a configuration file the runtime
parsed reaches modelgen unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from modelgen.analysis.identifiability import filter_tuning
from modelgen.models import get_model
from runtime.contract.loader import load_manifest
from runtime.io.config import load_config

from cli_support import REPO

SHIPPED = ["eha", "eha_linear", "eha_valve2", "eha_current", "eha_flow", "eha_flow_valve2",
           "eha_leakage", "eha_chambers"]


def _same(a, b, where):
    for key in ("q", "p0", "z0", "r_std", "lo", "hi"):
        np.testing.assert_allclose(np.asarray(getattr(a, key)), np.asarray(b[key]), rtol=1e-12,
                                   atol=0, err_msg=f"{where}: {key}")
    assert dict(a.threshold) == dict(b["threshold"]), where
    assert tuple(a.flags_off) == tuple(b["flags_off"]), where


@pytest.mark.parametrize("name", SHIPPED)
def test_the_declared_tuning_reads_the_same_on_both_sides(name):
    spec = get_model(name)
    runtime_side = load_config(load_manifest(name, verify=False)).as_arrays()
    _same(filter_tuning(spec), runtime_side, name)


def test_a_configuration_file_reaches_modelgen_as_the_runtime_parsed_it():
    cfg = REPO / "examples" / "banks" / "eha_flow-drift.toml"
    arrays = load_config(load_manifest("eha_flow", verify=False), cfg).as_arrays()
    _same(filter_tuning(get_model("eha_flow"), arrays), arrays, cfg.name)
    # and it is not the declared tuning: the comparison can tell two tunings apart
    declared = filter_tuning(get_model("eha_flow"))
    assert dict(declared.threshold) != dict(arrays["threshold"]) or \
        tuple(declared.flags_off) != tuple(arrays["flags_off"])


def test_a_model_file_and_a_first_tuning_read_the_same(tmp_path, monkeypatch):
    import io
    import tomllib
    from modelgen.cli import tune
    from runtime.crossing import bank_ref
    monkeypatch.setenv("EHAFDD_CACHE_DIR", str(tmp_path / "cache"))
    path = str(REPO / "examples" / "models" / "ema.py")
    spec = get_model(path)
    manifest = load_manifest(bank_ref(path), verify=False)
    _same(filter_tuning(spec), load_config(manifest).as_arrays(), "ema.py")
    # a tuning neither side declared: the same TOML through the runtime's file parser and
    # through modelgen's reader of a tuning table
    toml = tmp_path / "first.toml"
    assert tune(path, str(toml), {"winding": 0.6, "friction": 1.5}, out_stream=io.StringIO()) == 0
    runtime_side = load_config(manifest, toml).as_arrays()
    _same(filter_tuning(spec, tomllib.loads(toml.read_text())), runtime_side, toml.name)
