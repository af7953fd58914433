"""A user's model whose sensors, faults and flags have other names than the paper's (and whose
truth measures them): generate, observability, study and diagnose work with no runtime edit --
the names reach the runtime only through the manifests."""

from __future__ import annotations

import json
import shutil

from modelgen.analysis import observability as ob
from modelgen.models import load_model_file


def test_renamed_sensors_faults_and_flags_work_end_to_end(cli, repo, tmp_path):
    model = tmp_path / "renamed_eha.py"
    shutil.copy(repo / "examples/models/renamed_eha.py", model)
    gen = tmp_path / "generated"
    r = cli(["generate", "--model", str(model), "--out", str(gen)])
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in gen.iterdir()) == ["renamed_eha", "renamed_truth"]
    man = json.loads((gen / "renamed_eha" / "manifest.json").read_text())
    assert man["dmatrix"]["faults"] == ["position", "delta_p", "seal", "oil"]
    assert man["dmatrix"]["kinds"] == ["sensor", "sensor", "process", "process"]
    assert man["dmatrix"]["flags"] == ["SL1", "SL2", "SL3", "OL1", "OL2", "OL3"]
    assert man["dmatrix"]["matrix"][0] == [1, 1, 0, 1, 1, 0]       # Table 2's LVDT row
    assert man["default_config"]["residuals"]["threshold"] == {"Ksd": 0.2, "beta": 0.35}

    # the report (the path `ehafdd observability --model FILE` takes; a short window here)
    spec, = load_model_file(model)
    opts = ob.ReportOptions(duration=0.15, window_start=0.02, window=0.1, short_window=0.02,
                            rank_step=0.002, n_linear_points=2, n_generic=6, ekf=False,
                            empirical=False, sweep_amplitudes=(), sweep_omegas=())
    report = ob.observability_report(spec, opts)
    assert set(report["isolable"]) == {"position", "delta_p", "seal", "oil"}
    assert all(report["isolable"].values())

    # a study whose scenario names the renamed sensor, simulated by the user's truth
    scenario = tmp_path / "position.toml"
    shutil.copy(repo / "examples/models/renamed-position-failure.toml", scenario)
    env = {"EHAFDD_GENERATED_DIR": str(gen)}
    out = tmp_path / "study"
    r = cli(["study", str(scenario), "--out", str(out), "--no-figures"], **env)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["diagnosis"] == "position" and res["expected"] == "position"
    assert res["signature"] == {"SL": [1, 1, 0], "OL": [1, 1, 0]}
    assert set(res["estimates"]["E1"]) == {"seal", "oil"}
    assert res["config"] == "declared tuning of renamed_eha"

    # its recording, diagnosed
    r = cli(["diagnose", str(out / "recording.csv"), "--model", "renamed_eha",
             "--out", str(tmp_path / "diag"), "--no-figures"], **env)
    assert r.returncode == 0, r.stderr
    diag = json.loads((tmp_path / "diag" / "result.json").read_text())
    assert diag["diagnosis"] == "position" and diag["signature"] == res["signature"]

    # a paper name is now an unknown target, and the error lists the model's own
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario.read_text().replace('"position"', '"lvdt"'))
    r = cli(["study", str(bad), "--out", str(tmp_path / "bad"), "--no-figures"], **env)
    assert r.returncode == 2
    assert "fault targets of model 'renamed_eha': position, delta_p, current, seal, oil; got 'lvdt'" in r.stderr
