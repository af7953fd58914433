"""Drifting constants estimated as nuisance random walks (``modelgen.nuisance``; ``ehafdd
design --nuisance``).

References: the base model's own dynamics evaluated with the constant changed (the variant with
``k_c = 1 + d`` must be the base with ``c (1 + d)``, exactly); the plant's known drift, which the
variant's ``k_c`` estimate must follow while the fault parameters stay where the base bank
puts them on a plant without that drift; the model-file loader, for the written file.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from cli_support import REPO, run_cli
from modelgen.errors import ModelSpecError
from modelgen.models import get_model, load_model_file
from modelgen.nuisance import random_walk_variant, truths_of, variant_file_text
from modelgen.spec import Symbols


def _evaluate(spec, build, values: dict) -> dict:
    """``build`` (dynamics or measure) of ``spec`` at numeric ``values`` of every symbol."""
    out = build(Symbols(values))
    return {k: float(ca.evalf(v)) if isinstance(v, (ca.SX, ca.MX)) else float(v)
            for k, v in out.items()}


def _point(spec, rng) -> dict:
    vals = dict(spec.constant_values())
    for q in spec.states + spec.input_states + spec.inputs:
        vals[q.name] = float(rng.normal())
    for p in spec.parameters:
        vals[p.name] = vals[p.nominal] * float(rng.uniform(0.8, 1.2))
    return vals


@pytest.mark.parametrize("constant", ["beq", "C2g", "C1g"])
def test_the_variant_is_the_base_with_the_constant_scaled(constant):
    base = get_model("eha")
    var = random_walk_variant("eha", {constant: 0.1})
    k = f"k_{constant}"
    assert [p.name for p in var.parameters] == [p.name for p in base.parameters] + [k]
    rng = np.random.default_rng(4)
    for _ in range(5):
        vals = _point(base, rng)
        d = float(rng.uniform(-0.2, 0.2))
        moved = dict(vals, **{constant: vals[constant] * (1 + d)})
        got = _evaluate(var, var.dynamics, dict(vals, **{k: 1 + d, f"{k}_nom": 1.0}))
        want = _evaluate(base, base.dynamics, moved)
        assert got.keys() == want.keys()
        for name in want:
            assert got[name] == pytest.approx(want[name], rel=1e-12, abs=1e-12)
        got_y = _evaluate(var, var.measure, dict(vals, **{k: 1 + d, f"{k}_nom": 1.0}))
        assert got_y == pytest.approx(_evaluate(base, base.measure, moved), rel=1e-12)
    p = var.parameters[-1]
    assert (p.fault, p.nominal) == (f"{constant}_change", f"{k}_nom")
    assert len({q.flag for q in var.parameters}) == len(var.parameters)
    t = var.tuning
    assert t["model"] == var.name == f"eha_rw_{constant}"
    assert t["filter"]["p0_std"][k] == 0.1 and t["residuals"]["threshold"][k] == 0.3


def test_constants_that_cannot_walk_are_refused():
    for drifts, words in (({"Area": 0.1}, "no constant 'Area'"),
                          ({"Ksd_nom": 0.1}, "nominal"),
                          ({"beq": 0.0}, "drift > 0"), ({}, "at least one")):
        with pytest.raises(ModelSpecError) as e:
            random_walk_variant("eha", drifts)
        assert words in str(e.value) and e.value.field == "nuisance"


def test_the_written_file_is_a_model_file_with_its_bases_truths(tmp_path):
    path = tmp_path / "v.py"
    path.write_text(variant_file_text("eha_flow_valve2", {"beq": 0.1, "C2g": 0.2}, "test"))
    (spec,) = load_model_file(path)
    assert spec.name == "eha_flow_valve2_rw_beq_C2g" and spec.truth == "eha_truth"
    ema = str(REPO / "examples" / "models" / "ema.py")
    assert truths_of("eha") == {} and truths_of(ema)
    path2 = tmp_path / "ema_rw.py"
    name = next(c.name for c in get_model(ema).constants if c.calibrate is not None
                and get_model(ema).constant_values()[c.name] != 0)
    path2.write_text(variant_file_text(ema, {name: 0.05}))
    (s2,) = load_model_file(path2)
    assert s2.truth == get_model(ema).truth


BEQ_CAMPAIGN = {
    "name": "beq-walk", "seed": 21, "duration_s": 0.5, "model": "eha",
    "target_false_alarms_per_hour": 1.0,
    "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
    "plant": {"beq": {"rel": [-0.1, 0.1]}}, "fault_free": {"runs": 16},
    "fault": [{"target": "flex_seal", "mode": "step", "scale": 2.25, "runs": 4,
               "start_s": [0.2, 0.3]}]}


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nuisance")
    camp = tmp / "camp.toml"
    import tomli_w
    camp.write_text(tomli_w.dumps(BEQ_CAMPAIGN))
    r = run_cli(["design", str(camp), "--out", str(tmp / "bank.toml"), "--nuisance", "beq",
                 "--workers", "1"])
    assert r.returncode == 0, r.stderr
    return tmp, r, json.loads((tmp / "bank-design" / "design.json").read_text())


def test_design_writes_and_uses_the_variant(designed):
    tmp, r, res = designed
    nz = res["nuisance"]
    assert nz["constants"] == ["beq"] and nz["drifts"] == {"beq": 0.1}
    assert "beq: estimated as a random walk (named" in r.stdout
    assert [f["column"] for f in res["flags"]][-3:] == ["KB1", "KB2", "KB3"]
    text = (tmp / "bank.toml").read_text()
    assert 'model = "eha_rw_beq"' in text
    assert res["validation"] is not None and "flex_seal" in res["validation"]["isolation"]


def test_the_walk_follows_the_drift_and_leaves_the_fault_parameters(designed):
    """A plant with friction 8 % up: the variant's k_beq estimates follow it (within 3 %), and
    its Ksd estimates stay nearer nominal than the base bank's on the same plant."""
    tmp, _, res = designed
    from runtime.crossing import bank_ref
    from runtime.engine.bank import Bank
    from runtime.engine.truth import Truth
    from runtime.io.config import load_config
    from runtime.contract.loader import load_manifest
    from runtime.io.scenario import parse_scenario
    from runtime.studies.simulate import simulate
    ref = bank_ref(res["nuisance"]["model_file"])
    var = Bank(ref, load_config(load_manifest(ref), tmp / "bank.toml"))
    base = Bank("eha")
    sc = parse_scenario({"name": "beq-up", "duration_s": 0.5, "seed": 5, "model": "eha",
                         "command": {"offset_deg": 0.5, "amplitude_deg": 0.5,
                                     "omega_rad_s": 18.0},
                         "plant": {"beq": {"rel": 0.08}}, "fault": []})

    def final(bank, name):
        data = simulate(sc, bank, Truth(bank.truth_ref))
        states = [s["name"] for s in bank.manifest["states"]]
        j = states.index(name)
        nominal = next(p.nominal for p in bank.manifest.parameters if p.name == name)
        last = data.t >= data.t[-1] - 0.1
        return np.nanmean(data.estimates[last, :, j], axis=0) / nominal - 1.0
    kb = final(var, "k_beq")
    assert np.all(np.abs(kb - 0.08) < 0.03), kb
    assert np.max(np.abs(final(var, "Ksd"))) < np.max(np.abs(final(base, "Ksd"))), (
        final(var, "Ksd"), final(base, "Ksd"))


def test_auto_estimates_nothing_the_base_already_tolerates(tmp_path):
    import tomli_w
    camp = dict(BEQ_CAMPAIGN, plant={"beq": {"rel": [-0.002, 0.002]}},
                fault_free={"runs": 8}, fault=[])
    path = tmp_path / "camp.toml"
    path.write_text(tomli_w.dumps(camp))
    r = run_cli(["design", str(path), "--out", str(tmp_path / "bank.toml"), "--nuisance",
                 "auto", "--workers", "1"])
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "bank-design" / "design.json").read_text())
    assert res["nuisance"]["constants"] == [] and res["nuisance"]["model_file"] is None
    assert not res["nuisance"]["checked"]["beq"]["exceeds"]
    assert "no constant needs it" in r.stdout
    assert (tmp_path / "bank.toml").is_file()


def test_a_constant_the_campaign_does_not_declare_drifting_is_refused(tmp_path):
    import tomli_w
    path = tmp_path / "camp.toml"
    path.write_text(tomli_w.dumps(BEQ_CAMPAIGN))
    r = run_cli(["design", str(path), "--out", str(tmp_path / "bank.toml"), "--nuisance", "C2g"])
    assert r.returncode == 2 and "--nuisance" in r.stderr and "declares no drift" in r.stderr
    assert "Traceback" not in r.stderr


def test_auto_estimates_the_drift_the_base_cannot_tolerate(tmp_path):
    """The paper's bank (its declared tuning as the base) tolerates beq to about 0.85 %; a
    declared drift of +-10 % is estimated as a random walk."""
    import tomli_w
    camp = dict(BEQ_CAMPAIGN, fault_free={"runs": 12})
    path = tmp_path / "camp.toml"
    path.write_text(tomli_w.dumps(camp))
    r = run_cli(["design", str(path), "--out", str(tmp_path / "bank.toml"), "--nuisance",
                 "auto", "--workers", "1", "--no-validation"])
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "bank-design" / "design.json").read_text())
    nz = res["nuisance"]
    assert nz["constants"] == ["beq"] and (tmp_path / "bank-design" / "eha_rw_beq.py").is_file()
    assert "beq: estimated as a random walk (the base configuration tolerates" in r.stdout
    tol = float(nz["why"]["beq"].split("tolerates ")[1].split(" %")[0])
    assert 0.1 < tol < 10.0          # the paper's bank: about 0.85 % (docs/robustness.md)
