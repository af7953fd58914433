"""The campaign file's *structure*, fuzzed: fault-free runs only, faults only, one class, a class
with one run, every run of a class failing, faults inside the warm-up (no fault-free time), a
class of a target outside the D-matrix.  Every structure gives a summary, its Markdown and a
designed configuration (or a statement in it that nothing could be designed, and why); "no fault
class" and "no fault-free time" are reported as such, never as a number.

The fuzz builds run records to the schema :func:`runtime.studies.campaign.run_one` writes (a
failed run carries ``error``, as ``run_one`` records a non-finite truth) and checks
:func:`summarize` and the writers against counts made here from the records; a few real tiny
campaigns go through ``run_campaign`` and the command line.
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cli_support import run_cli
from runtime.contract.loader import load_manifest
from runtime.engine.bank import Bank
from runtime.errors import ScenarioError
from runtime.fdi.diagnosis import extended_dmatrix
from runtime.io.campaign_file import parse_campaign, plan_runs
from runtime.io.config import parse_config
from runtime.io.detector_config import ALL_TESTS, TESTS, parse_detectors
from runtime.report.campaign import summary_markdown
from runtime.studies import campaign as campaign_mod
from runtime.studies.campaign import _bank_files, plan_record, run_campaign
from runtime.studies.campaign_stats import designed_config_toml, summarize

MODEL = "eha"
SENSORS = ("lvdt", "pressure", "current")        # current: an input, outside the D-matrix
PROCESS = ("flex_seal", "bulk_modulus")
LACKING = ("leakage",)                           # a fault of eha_leakage, not of eha


@pytest.fixture(scope="module")
def setup():
    camp0 = parse_campaign({"seed": 0, "fault_free": {"runs": 1}})
    bank_data, det_data, src = _bank_files(camp0)
    manifest = load_manifest(MODEL)
    cfg = parse_config(bank_data, manifest, src)
    det = parse_detectors(det_data, manifest, cfg.residuals, src)
    bank = Bank(MODEL, cfg)
    xdm = extended_dmatrix(bank.manifest)
    npc = xdm.n_parameter_columns
    n_cols = {"threshold": npc, "cusum": npc, "glr": npc, "nis": len(xdm.columns) - npc}
    return bank, det, bank_data, src, xdm, n_cols


def campaign_dict(n_ff, classes, duration, seed):
    d = {"seed": seed, "duration_s": duration, "fault_free": {"runs": n_ff}, "fault": []}
    for k, (target, runs, start_frac, _fail) in enumerate(classes):
        f = {"name": f"c{k}-{target}", "target": target, "runs": runs,
             "start_s": round(start_frac * duration, 6)}
        if target in PROCESS + LACKING:
            f.update(mode="step", scale=2.0)
        else:
            f["mode"] = "zero"
        d["fault"].append(f)
    return d


def synthetic_records(camp, plan, fails, rng, labels, n_cols, warmup):
    """Records as run_one writes them: the fields of the plan, and per test a verdict and peaks
    drawn at random (peaks before the fault only where there is fault-free time after warm-up)."""
    recs = []
    for spec in plan:
        rec, sc = plan_record(spec)
        f = sc.faults[0] if sc.faults else None
        if fails[spec["group"]](spec["run"]):
            rec["error"] = "truth became non-finite at t = 0.01 s (synthetic)"
            recs.append(rec)
            continue
        end = camp.duration_s if f is None else f.start_s
        has_pre = end - warmup > 0
        tests = {}
        for t in ALL_TESTS:
            diag = labels[int(rng.integers(len(labels)))]
            fa = bool(has_pre and rng.random() < 0.2)
            det_at = (None if f is None or rng.random() < 0.3
                      else round(f.start_s + float(rng.uniform(0, 0.01)), 9))
            tests[t] = {"diagnosis": diag, "alarm": diag if diag not in ("none", "unknown")
                        else None, "alarm_at_s": det_at, "settled_at_s": det_at,
                        "first_flag_at_s": det_at, "detect_at_s": det_at, "false_alarm": fa}
        peaks = {}
        for t in TESTS:
            pre = [None if not has_pre or rng.random() < 0.1 else float(rng.exponential(0.1))
                   for _ in range(n_cols[t])]
            post = [None if f is None or rng.random() < 0.1 else float(rng.exponential(1.0))
                    for _ in range(n_cols[t])]
            peaks[t] = {"pre": pre, "post": post}
        rec.update(tests=tests, peaks=peaks, invalid_estimators=[], estimate_error=None,
                   error=None)
        recs.append(rec)
    return recs


def check_summary(s, camp, recs, bank, bank_data, src, det):
    good = [r for r in recs if not r.get("error")]
    faulty = [r for r in good if r["target"] is not None]
    rc = bank.config.residuals
    json.dumps(s, allow_nan=False)                          # JSON-ready, no NaN
    assert s["runs"] == {"total": len(recs), "fault_free": len(good) - len(faulty),
                         "faulty": len(faulty), "failed": len(recs) - len(good)}
    hours = sum(max(0.0, (camp.duration_s if r["start_s"] is None else r["start_s"])
                    - rc.warmup_s) for r in good) / 3600.0
    assert s["fault_free_hours"] == pytest.approx(hours, rel=1e-5, abs=0)
    for test in ALL_TESTS:
        v = s["verdict"]["all"][test]
        if hours > 0:
            assert v["false_alarms"] == sum(r["tests"][test]["false_alarm"] for r in good)
        else:                                               # no evidence: unknown, with reason
            assert v["false_alarms"] is None and "no fault-free time" in v["reason"]
            assert s["statistics"][test]["false_alarms"]["per_hour"] is None
            assert not v["meets_99_percent_and_no_false_alarm"]
        if faulty:
            k = sum(r["tests"][test]["diagnosis"] == r["expected"] for r in faulty)
            assert v["correct_isolation"] == pytest.approx(k / len(faulty), abs=1e-6)
        else:
            assert v["correct_isolation"] is None and "no faulty runs" in v["reason"]
            assert not v["meets_99_percent_and_no_false_alarm"]
        cm = s["statistics"][test]["confusion"]
        assert sum(map(sum, cm["counts"])) == len(good)
    for t in TESTS:
        roc = s["roc"][t]
        assert (roc["p_detect"][0] is None) == (not faulty)
        assert all(v is None for v in roc["false_alarms_per_hour"]) == (not hours > 0)
    for g in camp.groups:
        rs = [r for r in recs if r["group"] == g.name]
        n_bad = sum(1 for r in rs if r.get("error"))
        assert s["groups"][g.name]["failed"] == n_bad
        assert ("reason" in s["groups"][g.name]) == (n_bad == len(rs))
    md = summary_markdown(s)
    assert md.startswith(f"# Campaign {camp.name}")
    if not hours > 0:
        assert "no fault-free time" in md and "| unknown |" in md
    if not faulty:
        assert "no faulty runs" in md
    toml = designed_config_toml(s, bank_data, src)
    has_pre = any(v is not None for r in good for t in TESTS for v in r["peaks"][t]["pre"])
    if not s["design"]:
        assert "nothing could be designed" in toml and "Why:" in toml
        assert not (hours > 0 and has_pre)
    else:
        data = tomllib.loads(toml)                          # the designed file loads and parses
        dets = data.pop("detectors")
        cfg = parse_config(data, bank.manifest, "bank-designed.toml")
        parse_detectors(dets, bank.manifest, cfg.residuals, "bank-designed.toml")
        for d in s["design"].values():
            assert all(c["threshold"] is not None and c["threshold"] > 0
                       for c in d["columns"].values())


classes_st = st.lists(st.tuples(st.sampled_from(SENSORS + PROCESS + LACKING), st.integers(1, 3),
                                st.sampled_from([0.0, 0.2, 0.5, 0.9]),
                                st.sampled_from(["none", "some", "all"])), max_size=4)


@settings(max_examples=400, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(n_ff=st.integers(0, 3), ff_fail=st.sampled_from(["none", "some", "all"]),
       classes=classes_st, duration=st.sampled_from([0.02, 0.05, 0.5]),
       seed=st.integers(0, 2**32 - 1))
def test_every_structure_gives_a_summary(setup, n_ff, ff_fail, classes, duration, seed):
    bank, det, bank_data, src, xdm, n_cols = setup
    if n_ff == 0 and not classes:
        return                                  # "no runs": refused at parse time (tested below)
    lacking = [k for k, c in enumerate(classes) if c[0] in LACKING]
    if lacking:                                 # refused when the file is read, naming it
        with pytest.raises(ScenarioError) as exc:
            parse_campaign(campaign_dict(n_ff, classes, duration, seed))
        assert f"fault[{lacking[0]}].target: expected one of the fault targets of model 'eha'" \
            in str(exc.value) and "got 'leakage'" in str(exc.value)
        event("refused: a target the model lacks")
        return
    camp = parse_campaign(campaign_dict(n_ff, classes, duration, seed))
    plan = plan_runs(camp)
    modes = {"fault-free": ff_fail, **{f"c{k}-{c[0]}": c[3] for k, c in enumerate(classes)}}
    first = {}
    for sp in plan:
        first.setdefault(sp["group"], sp["run"])
    fails = {g: (lambda run, m=m, g=g: m == "all" or (m == "some" and run == first[g]))
             for g, m in modes.items()}
    rng = np.random.default_rng(seed)
    labels = ["none", *xdm.base.faults, "unknown"]
    recs = synthetic_records(camp, plan, fails, rng, labels, n_cols, bank.config.residuals.warmup_s)
    s = summarize(camp, recs, bank, det, "0" * 64)
    check_summary(s, camp, recs, bank, bank_data, src, det)
    event("summarised")                         # the shapes reached (--hypothesis-show-statistics)
    for what, hit in [("no faulty run", s["runs"]["faulty"] == 0),
                      ("no fault-free time", not s["fault_free_hours"]),
                      ("a group whose every run failed",
                       any("reason" in g for g in s["groups"].values())),
                      ("a class with one run", any(c[1] == 1 for c in classes)),
                      ("one class", len(classes) == 1 and n_ff == 0),
                      ("nothing designed", not s["design"])]:
        if hit:
            event(what)


@pytest.mark.parametrize("structure", ["fault-free only", "faults only, in the warm-up",
                                       "every run failed"])
def test_edge_structures_explicitly(setup, structure):
    """The three structures the fuzz must reach, named (the fuzz draws them among others)."""
    bank, det, bank_data, src, xdm, n_cols = setup
    rc = bank.config.residuals
    if structure == "fault-free only":
        d = campaign_dict(3, [], 0.05, 1)
        fails = {"fault-free": lambda run: False}
    elif structure == "faults only, in the warm-up":
        d = campaign_dict(0, [("lvdt", 2, 0.2, "none"), ("flex_seal", 1, 0.2, "none")], 0.05, 1)
        fails = {"c0-lvdt": lambda run: False, "c1-flex_seal": lambda run: False}
    else:
        d = campaign_dict(1, [("pressure", 2, 0.5, "all")], 0.5, 1)
        fails = {"fault-free": lambda run: True, "c0-pressure": lambda run: True}
    camp = parse_campaign(d)
    recs = synthetic_records(camp, plan_runs(camp), fails, np.random.default_rng(0),
                             ["none", *xdm.base.faults, "unknown"], n_cols, rc.warmup_s)
    s = summarize(camp, recs, bank, det, "0" * 64)
    check_summary(s, camp, recs, bank, bank_data, src, det)
    if structure == "fault-free only":
        assert s["runs"]["faulty"] == 0 and s["fault_free_hours"] > 0 and s["design"]
    elif structure == "faults only, in the warm-up":
        assert s["fault_free_hours"] == 0 and s["design"] == {}
        assert set(s["design_reason"]) == set(TESTS)
    else:
        assert s["runs"]["failed"] == 3 and s["statistics"]["threshold"]["classes"] == {}
        assert all("every run" in g["reason"] for g in s["groups"].values())


# -- real tiny campaigns -----------------------------------------------------------------------

def write(tmp_path, name, text):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def test_cli_fault_free_only_campaign(tmp_path):
    """The issue's crash: a campaign of fault-free runs only (it crashed in the summary)."""
    p = write(tmp_path, "ff", 'seed = 1\nduration_s = 0.05\n[fault_free]\nruns = 3\n')
    r = run_cli(["campaign", str(p), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "no faulty runs" in r.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["runs"] == {"total": 3, "fault_free": 3, "faulty": 0, "failed": 0}
    assert s["fault_free_hours"] == pytest.approx(3 * 0.02 / 3600, rel=1e-4)
    v = s["verdict"]["all"]["threshold"]
    assert v["correct_isolation"] is None and "no faulty runs" in v["reason"]
    assert v["false_alarms"] == 0
    assert "no faulty runs" in (tmp_path / "o" / "summary.md").read_text()
    toml = tomllib.loads((tmp_path / "o" / "bank-designed.toml").read_text())
    assert set(toml["detectors"]) >= {"cusum", "glr", "nis"}
    assert sorted(p.name for p in (tmp_path / "o").glob("roc-*.png")) == \
        [f"roc-{t}.png" for t in sorted(TESTS)]


def test_cli_faults_only_inside_the_warm_up(tmp_path):
    """No fault-free time at all: the false-alarm rate is unknown, nothing is designed."""
    p = write(tmp_path, "fo", 'seed = 2\nduration_s = 0.05\n[[fault]]\ntarget = "lvdt"\n'
              'mode = "zero"\nruns = 2\nstart_s = 0.01\n')
    r = run_cli(["campaign", str(p), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert r.returncode == 0, r.stderr
    assert "false alarms unknown" in r.stdout and "no fault-free time" in r.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["fault_free_hours"] == 0 and s["design"] == {}
    assert s["verdict"]["all"]["combined"]["false_alarms"] is None
    text = (tmp_path / "o" / "bank-designed.toml").read_text()
    assert "nothing could be designed" in text and "no fault-free time" in text
    assert tomllib.loads(text) == {}                     # comments only: loads as nothing


def test_a_class_whose_every_run_fails(tmp_path, monkeypatch):
    """Runs fail as run_one records them (the truth became non-finite); a class of failed runs
    is reported, the others are summarised."""
    real = campaign_mod.simulate

    def simulate(sc, bank, truth, *a, **kw):
        if sc.faults and sc.faults[0].target == "pressure":
            raise FloatingPointError("truth state non-finite at t = 0.02 s (test)")
        return real(sc, bank, truth, *a, **kw)

    monkeypatch.setattr(campaign_mod, "simulate", simulate)
    camp = parse_campaign({"seed": 3, "duration_s": 0.05, "fault_free": {"runs": 1},
                           "fault": [{"target": "pressure", "mode": "zero", "runs": 2,
                                      "start_s": 0.04},
                                     {"target": "flex_seal", "mode": "step", "scale": 2.0,
                                      "runs": 1, "start_s": 0.04}]})
    s = run_campaign(camp, tmp_path / "o", workers=1, progress=False)
    assert s["runs"] == {"total": 4, "fault_free": 1, "faulty": 1, "failed": 2}
    assert s["groups"]["pressure-zero"]["failed"] == 2 and "every run" in \
        s["groups"]["pressure-zero"]["reason"]
    assert "pressure" not in s["statistics"]["threshold"]["classes"]
    md = (tmp_path / "o" / "summary.md").read_text()
    assert "## Failed runs" in md and "pressure-zero: every run" in md
    assert (tmp_path / "o" / "bank-designed.toml").is_file()


def test_a_class_whose_target_the_model_lacks(tmp_path):
    """leakage is a fault of eha_leakage, not of eha: refused when the file is read, exit 2."""
    p = write(tmp_path, "lk", 'seed = 1\nduration_s = 0.05\n[[fault]]\ntarget = "leakage"\n'
              'mode = "step"\nscale = 2.0\nruns = 1\nstart_s = 0.04\n')
    r = run_cli(["campaign", str(p), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "fault[0].target: expected one of the fault targets of model 'eha'" in r.stderr
    assert "got 'leakage'" in r.stderr and not (tmp_path / "o").exists()
