"""A model of the user's own, in a file outside the package: the README's walkthrough
(``examples/models/my_eha.py``) -- report, generate, check, change, run a fault study."""

from __future__ import annotations

import json
import shutil

from modelgen.analysis import observability as ob
from modelgen.models import load_model_file


def test_walkthrough_declare_check_generate_and_run(cli, repo, tmp_path):
    model = tmp_path / "my_eha.py"
    shutil.copy(repo / "examples/models/my_eha.py", model)
    gen = tmp_path / "generated"

    # check it: the report runs on the file (a short window here; the CLI takes the same path)
    spec, = load_model_file(model)
    opts = ob.ReportOptions(duration=0.15, window_start=0.02, window=0.1, short_window=0.02,
                            rank_step=0.002, n_linear_points=2, n_generic=6, ekf=False,
                            empirical=False, sweep_amplitudes=(), sweep_omegas=())
    report = ob.observability_report(spec, opts)
    assert report["model"] == "my_eha"
    assert all(e["observable"] for e in report["estimators"].values())
    assert all(report["isolable"].values())

    # generate it (with its truth) outside the package, and check it
    r = cli(["generate", "--model", str(model), "--out", str(gen)])
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in gen.iterdir()) == ["eha_truth", "my_eha"]
    assert (gen / "my_eha" / "my_eha_bank.c").is_file()
    r = cli(["generate", "--model", str(model), "--out", str(gen), "--check"])
    assert r.returncode == 0 and "up to date" in r.stdout, r.stdout + r.stderr
    # and in single precision
    r = cli(["generate", "--model", str(model), "--out", str(gen), "--precision", "float"])
    assert r.returncode == 0 and (gen / "my_eha_f32" / "manifest.json").is_file(), r.stderr

    # run a fault study on it: the scenario names the model, the generated/ folder is the user's
    scenario = tmp_path / "lvdt.toml"
    shutil.copy(repo / "examples/models/my-eha-lvdt-failure.toml", scenario)
    out = tmp_path / "study"
    r = cli(["study", str(scenario), "--config", str(repo / "examples/models/my_eha.toml"),
             "--out", str(out), "--no-figures", "--no-recording"], EHAFDD_GENERATED_DIR=str(gen))
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["model"] == "my_eha" and res["diagnosis"] == "lvdt"
    r = cli(["study", str(scenario), "--config", str(repo / "examples/models/my_eha.toml"),
             "--precision", "float", "--out", str(tmp_path / "f"), "--no-figures",
             "--no-recording"], EHAFDD_GENERATED_DIR=str(gen))
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "f" / "result.json").read_text())["diagnosis"] == "lvdt"

    # change the model: the check names what is stale, until it is regenerated
    model.write_text(model.read_text().replace('T=10e-6,', 'T=10e-6, notes=("changed",),'))
    r = cli(["generate", "--model", str(model), "--out", str(gen), "--check"])
    assert r.returncode == 1 and f"stale:   {gen / 'my_eha' / 'manifest.json'}" in r.stdout
    assert cli(["generate", "--model", str(model), "--out", str(gen)]).returncode == 0
    assert cli(["generate", "--model", str(model), "--out", str(gen), "--check"]).returncode == 0


def test_a_broken_user_model_is_a_usage_error(cli, tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from modelgen.spec import ModelSpec\n\ndef model():\n    return 42\n")
    r = cli(["generate", "--model", str(bad), "--out", str(tmp_path / "g")])
    assert r.returncode == 2 and "ModelSpec" in r.stderr
    assert not (tmp_path / "g").exists()
