"""Campaigns: the file's errors name the field; the plan is a function of the campaign seed; the
summary is the same bytes (apart from ``run_info``) on one process, a local pool and a Dask
cluster; a killed campaign resumes without losing or repeating a run; the records agree with
``run_study`` and the ROC sweep with the flags; the designed configuration loads and runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli_support import REPO, clean_env, run_cli
from runtime.io.campaign_file import load_campaign, parse_campaign, plan_runs
from runtime.studies.campaign import progress_bar, run_campaign
from runtime.studies.campaign_records import read_results
from runtime.io.config import parse_config
from runtime.io.detector_config import parse_detectors
from runtime.errors import ScenarioError
from runtime.contract.loader import load_manifest
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study
from runtime.io.tomlio import read_toml

SMALL = REPO / "examples" / "campaign-small.toml"


def stable(path: Path) -> str:
    """summary.json without its last top-level object, run_info."""
    text = path.read_text()
    assert list(json.loads(text))[-1] == "run_info"
    return text.split('\n  "run_info": ')[0]


@pytest.fixture(scope="module")
def small():
    return load_campaign(SMALL)


@pytest.fixture(scope="module")
def serial(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return out, run_campaign(small, out, workers=1, progress=False)


# -- the campaign file ---------------------------------------------------------------------------

def base(**kw):
    d = {"seed": 1, "duration_s": 0.5, "fault_free": {"runs": 1},
         "fault": [{"target": "lvdt", "mode": "zero", "runs": 1, "start_s": [0.1, 0.3]}]}
    d.update(kw)
    return d


@pytest.mark.parametrize("data, needle", [
    (base(seed=-1), "seed: expected an integer >= 0"),
    ({"duration_s": 0.5}, "seed: missing"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "runs": 1, "start_s": [0.3, 0.1]}]),
     "fault[0].start_s: min 0.3 is above max 0.1"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "runs": 1, "start_s": [0.1, 0.6]}]),
     "fault[0].start_s: up to 0.6 s is not before the end of a run"),
    (base(fault=[{"target": "flex_seal", "mode": "step", "runs": 1, "start_s": 0.1,
                  "scale": "x"}]), "fault[0].scale: expected a number, got 'x'"),
    (base(fault=[{"target": "lvdt", "mode": "ofset", "runs": 1, "start_s": 0.1}]),
     "fault[0] ('lvdt-ofset'): run 1 draws an invalid scenario"),
    (base(fault=[{"target": "lvdt", "mode": "zero", "start_s": 0.1}]), "fault[0].runs: missing"),
    (base(fault=[{"target": "flex_seal", "mode": "ramp", "runs": 1, "start_s": 0.1,
                  "scale": 2.0}]), "fault[0].ramp_s: a ramp needs ramp_s"),
    (base(fault=[{"target": "lvdt", "mode": "bias", "runs": 1, "start_s": 0.1,
                  "value": {"min": 0, "max": 1e-3, "log": True}}]),
     "fault[0].value.min: a log-uniform range needs min > 0"),
    (base(command={"omega": 18}), "command.omega: unknown key"),
    (base(faults=[]), "faults: unknown key"),
    (base(fault_free={"runs": 0}, fault=[]), "no runs"),
])
def test_bad_campaign_files_name_the_field(data, needle):
    with pytest.raises(ScenarioError) as exc:
        parse_campaign(data, "c.toml")
    assert needle in str(exc.value)


def test_a_bad_campaign_file_exits_2_through_the_cli(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('seed = 1\n[[fault]]\ntarget = "lvdt"\nmode = "zero"\nruns = 1\n'
                   'start_s = [0.1, "late"]\n')
    r = run_cli(["campaign", str(bad), "--out", str(tmp_path / "out")])
    assert r.returncode == 2 and "fault[0].start_s[1]: expected a number" in r.stderr
    assert "Traceback" not in r.stderr


def test_workers_and_scheduler_together_exit_2(tmp_path):
    r = run_cli(["campaign", str(SMALL), "--out", str(tmp_path), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"])
    assert r.returncode == 2 and "not allowed with" in r.stderr and not (tmp_path / "runs.jsonl").exists()


def test_the_plan_is_a_function_of_the_campaign_seed(small):
    a, b = plan_runs(small), plan_runs(small)
    assert a == b and len(a) == small.n_runs == 40
    assert len({s["seed"] for s in a}) == len(a)
    for s in a:
        sc = parse_scenario(s["scenario"])
        assert 0.4 <= sc.command.offset_deg <= 0.6 and 15 <= sc.command.omega_rad_s <= 21
        if sc.faults:
            assert 0.1 <= sc.faults[0].start_s <= 0.3
    other = parse_campaign({**read_toml(SMALL, ScenarioError), "seed": 7}, str(SMALL))
    assert [s["seed"] for s in plan_runs(other)] != [s["seed"] for s in a]


# -- executors give the same bytes ---------------------------------------------------------------

@pytest.fixture(scope="module")
def pooled(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("pool")
    return out, run_campaign(small, out, workers=2, progress=False)


def test_local_pool_equals_one_process(serial, pooled):
    out, s1 = serial
    out2, s2 = pooled
    assert s1["run_info"]["executor"] == "serial" and s2["run_info"]["executor"] == "process-pool"
    assert stable(out / "summary.json") == stable(out2 / "summary.json")
    assert sorted((out / "runs.jsonl").read_bytes().splitlines()) == \
        sorted((out2 / "runs.jsonl").read_bytes().splitlines())


# by hand: each task takes ceil(remaining / (4 workers)) runs, at most 16
GUIDED = {(1000, 2): (80, 55, [15, 14, 12, 10, 9, 8, 7, 6, 5, 5, 4, 4, 3, 3, 2, 2, 2, 2] + [1] * 7),
          (40, 2): (18, 0, [5, 5, 4, 4, 3, 3, 2, 2, 2, 2] + [1] * 8),
          (7, 3): (7, 0, [1] * 7), (1, 1): (1, 0, [1]), (0, 2): (0, 0, [])}


@pytest.mark.parametrize("n, workers", sorted(GUIDED))
def test_guided_chunks_cover_the_runs_in_order_and_shrink_to_single_runs(n, workers):
    from runtime.studies.campaign import MAX_CHUNK, _guided_chunks
    items = list(range(n))
    tasks = _guided_chunks(items, workers)
    assert [i for t in tasks for i in t] == items
    n_tasks, n_full, tail = GUIDED[(n, workers)]
    assert [len(t) for t in tasks] == [MAX_CHUNK] * n_full + tail and len(tasks) == n_tasks


def test_run_info_splits_the_cpu_of_the_compiled_loops_from_the_rest(serial, pooled):
    """Each executor reports its runs' CPU in the compiled truth and bank loops: positive and
    part of the run's CPU; the pool's workers report theirs through the futures."""
    _, s1 = serial
    _, s2 = pooled
    for info in (s1["run_info"], s2["run_info"]):
        st = info["stage_cpu_ms_per_run"]
        assert sorted(st) == ["bank", "truth"]
        assert st["truth"] > 0 and st["bank"] > 0
        assert st["truth"] + st["bank"] < info["cpu_ms_per_run"]


def test_dask_local_cluster_equals_one_process(small, serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, _ = serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        s = run_campaign(small, tmp_path, scheduler=cluster.scheduler_address, progress=False)
    assert s["run_info"]["executor"] == "dask" and s["run_info"]["workers"] == 2
    assert stable(out / "summary.json") == stable(tmp_path / "summary.json")


def test_kill_and_resume_loses_and_repeats_nothing(serial, tmp_path):
    out_ref, _ = serial
    out = tmp_path / "c"
    results = out / "runs.jsonl"
    p = subprocess.Popen([sys.executable, "-m", "runtime", "campaign", str(SMALL), "--out",
                          str(out), "--workers", "1"], cwd=REPO, env=clean_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            if results.is_file() and results.read_bytes().count(b"\n") >= 8:
                break
            time.sleep(0.01)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    done = results.read_bytes().count(b"\n")
    assert 8 <= done < 40, f"the campaign was not interrupted mid-way ({done} runs done)"
    assert not (out / "summary.json").exists()
    with open(results, "ab") as fh:                 # a write cut short by the kill
        fh.write(b'{"run": 39, "group": "bulk_mod')
    r = run_cli(["campaign", str(SMALL), "--out", str(out), "--workers", "2"])
    assert r.returncode == 0, r.stderr
    assert f"({40 - done} run now, {done} already done)" in r.stdout
    runs = [json.loads(line)["run"] for line in results.read_bytes().splitlines()]
    assert sorted(runs) == list(range(40))
    assert stable(out / "summary.json") == stable(out_ref / "summary.json")
    r = run_cli(["campaign", str(SMALL), "--out", str(out)])       # nothing left to do
    assert r.returncode == 0 and "(0 run now, 40 already done)" in r.stdout


def test_torn_last_line_is_cut_off(tmp_path):
    f = tmp_path / "runs.jsonl"
    f.write_bytes(b'{"run": 0}\n{"run": 1}\n{"run": 2, "gr')
    assert sorted(read_results(f, truncate=True)) == [0, 1]
    assert f.read_bytes() == b'{"run": 0}\n{"run": 1}\n'


def test_another_campaign_in_the_same_folder_is_refused(serial):
    out, _ = serial
    other = parse_campaign(base(), "other.toml")
    with pytest.raises(ScenarioError, match="holds results of another campaign"):
        run_campaign(other, out, workers=1, progress=False)


# -- what the records and the summary say --------------------------------------------------------

def test_records_agree_with_run_study(small, serial, tmp_path):
    out, _ = serial
    recs = read_results(out / "runs.jsonl")
    plan = {s["run"]: s for s in plan_runs(small)}
    for i in (0, 12, 25, 39):
        res = run_study(parse_scenario(plan[i]["scenario"], "s"), tmp_path / str(i),
                        figures=False, recording=False)
        v = recs[i]["tests"]["threshold"]
        assert v["diagnosis"] == res["diagnosis"]
        assert v["first_flag_at_s"] == pytest.approx(res["first_flag_at_s"], abs=1e-9) \
            if res["first_flag_at_s"] is not None else v["first_flag_at_s"] is None
        if res["isolation_time_s"] is not None:
            assert v["settled_at_s"] - recs[i]["start_s"] == pytest.approx(
                res["isolation_time_s"], abs=1e-9)


def test_roc_at_the_thresholds_in_use_matches_the_flags(serial):
    out, s = serial
    recs = [r for _, r in sorted(read_results(out / "runs.jsonl").items())]
    faulty = [r for r in recs if r["target"] is not None]
    for test in ("threshold", "cusum", "glr", "nis"):
        roc = s["roc"][test]
        mid = roc["scale"].index(1.0)
        detected = sum(r["tests"][test]["detect_at_s"] is not None for r in faulty)
        assert roc["p_detect"][mid] == pytest.approx(detected / len(faulty), abs=1e-6)
        fa = sum(r["tests"][test]["false_alarm"] for r in recs)
        assert roc["false_alarms_per_hour"][mid] == pytest.approx(
            fa / s["fault_free_hours"], rel=1e-5)
        assert roc["p_detect"] == sorted(roc["p_detect"], reverse=True)    # monotone sweep
        pred = roc["predicted_false_alarms_per_hour"]
        assert pred == sorted(pred, reverse=True) and pred[mid] is not None


def test_summary_reports_the_statistics(serial):
    out, s = serial
    st = s["statistics"]
    assert s["runs"] == {"total": 40, "fault_free": 10, "faulty": 30, "failed": 0}
    for test in ("threshold", "cusum", "glr", "nis", "combined"):
        cls = st[test]["classes"]
        assert set(cls) == {"none", "lvdt", "pressure", "flex_seal", "bulk_modulus"}
        assert {"detection", "isolation", "detection_delay", "isolation_delay"} <= set(cls["lvdt"])
        cm = st[test]["confusion"]
        assert cm["diagnosis"] == ["none", "lvdt", "pressure", "flex_seal", "bulk_modulus",
                                   "unknown"]
        assert sum(map(sum, cm["counts"])) == 40
    paper = s["verdict"]["paper"]["threshold"]
    assert paper["correct_isolation"] == 1.0 and paper["false_alarms"] == 0
    assert s["subsets"]["paper"]["groups"] == ["lvdt-zero", "pressure-zero", "flex_seal-step",
                                               "bulk_modulus-step"]
    for png in s["roc_png"]:
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "summary.md").read_text()
    assert "## Verdict" in md and "Confusion matrices" in md and "Threshold design" in md


def test_the_designed_configuration_loads_and_runs(serial, tmp_path):
    out, s = serial
    designed = out / "bank-designed.toml"
    data = read_toml(designed, ScenarioError)
    det = data.pop("detectors")
    manifest = load_manifest("eha")
    cfg = parse_config(data, manifest, str(designed))
    d = parse_detectors(det, manifest, cfg.residuals, str(designed))
    assert cfg.residuals.threshold == s["design"]["threshold"]["per_parameter"]
    assert d.scale == {"Ksd": 0.2, "beta": 0.35}     # z keeps the scale it was designed with
    assert list(d.glr.threshold) == [v["threshold"] for v in s["design"]["glr"]["columns"].values()]
    camp = parse_campaign({**base(), "bank": str(designed)}, str(tmp_path / "c.toml"))
    res = run_campaign(camp, tmp_path / "out", workers=1, progress=False)
    assert res["bank_config"] == "bank-designed.toml"
    assert res["tests"]["glr"]["thresholds"] == {c: v["threshold"] for c, v in
                                                 s["design"]["glr"]["columns"].items()}


def test_progress_bar_only_on_a_terminal(capsys):
    p = progress_bar(10)                  # pytest's stderr is no terminal: tqdm stays quiet
    p.update(10)
    p.close()
    assert capsys.readouterr().err == ""
    p = progress_bar(10, enabled=True)
    p.update(10)
    assert "10/10" in str(p)
    p.close()
    assert "runs:" in capsys.readouterr().err
