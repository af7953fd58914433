"""``ehafdd bench``: a quick run works, writes strict JSON with the documented keys, and every
method (the hand-written floor, the generated bank, ctypes, casadi, numpy, filterpy) agrees with the
generated bank.  No timing is asserted: benchmarks are never timed assertions of the suite.

These compile C (the bank, the floor) and take a few seconds, so they skip without a compiler.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

REQUIRED_KEYS = ("bank_ns_per_sample", "floor_ns_per_sample", "ratio_bank_to_floor",
                 "ratio_filterpy_to_bank", "pipeline_x_realtime", "regenerate_compile_s",
                 "study_100s_peak_rss_mb", "targets", "methods", "all_agree",
                 "ratio_export_to_bank", "pipeline_efficiency", "pipeline_ns_per_sample",
                 "pipeline_stages_together_slowdown", "pipeline_efficiency_limit_here",
                 "pipeline_efficiency_against_rows", "pipeline_efficiency_in_study",
                 "pipeline_to_stages_together", "ratio_bank_to_floor_pairs",
                 "ratio_bank_to_floor_rows")


def _compiler() -> str | None:
    env = os.environ.get("CC")
    return next((c for c in ([env] if env else ["cc", "gcc", "clang"]) if shutil.which(c)), None)


needs_cc = pytest.mark.skipif(_compiler() is None, reason="no C compiler ($CC, cc, gcc or clang "
                              "on PATH): the bench compiles the bank and the floor")


def _strict(obj):
    """json.loads that refuses NaN and Infinity."""
    def bad(token):
        raise ValueError(f"non-standard JSON constant {token}")
    return json.loads(obj, parse_constant=bad)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One ``python -m runtime bench --quick --json PATH`` shared by the tests of this module."""
    if _compiler() is None:
        pytest.skip("no C compiler")
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    repo = Path(__file__).resolve().parents[2]
    env = {k: v for k, v in os.environ.items() if k != "EHAFDD_GENERATED_DIR"}
    proc = subprocess.run([sys.executable, "-m", "runtime", "bench", "--quick", "--json", str(out)],
                          cwd=repo, capture_output=True, text=True, timeout=600, env=env)
    return proc, out


@needs_cc
def test_quick_bench_runs_and_every_method_agrees(quick_run):
    proc, out = quick_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = _strict(out.read_text())
    for key in REQUIRED_KEYS:
        assert key in res, key
    assert res["quick"] is True and res["all_agree"] is True and res["disagree"] == []
    # the pipeline's efficiency: in each round its slowest compiled stage (timed in that round)
    # over the study's own time per sample; the median of the rounds
    pipe = res["pipeline"]
    st = pipe["stages_together"]
    rounds = [max(a, b) / (w * 1e9 / pipe["samples"])
              for a, b, w in zip(st["truth_ns"]["values"], st["bank_ns"]["values"],
                                 pipe["wall_s"]["values"])]
    assert len(rounds) == 2
    assert res["pipeline_efficiency"] == pytest.approx(float(np.median(rounds)), rel=1e-12)
    # and against the study's own slower compiled stage, timed inside it: at most 1 (a thread's
    # CPU cannot exceed the wall time it ran in), and the median of the rounds
    inside = pipe["efficiency_in_study"]
    assert inside["n"] == 2 and 0 < inside["max"] <= 1.0 + 1e-9
    assert res["pipeline_efficiency_in_study"] == pytest.approx(inside["median"], rel=1e-12)
    per_sample = pipe["wall_s"]["median"] * 1e9 / pipe["samples"]
    limit = max(res["bank_ns_per_sample"], res["truth_ns_per_sample"]["median"])
    assert res["pipeline_efficiency_against_rows"] == pytest.approx(limit / per_sample, rel=1e-12)
    # the two stages at once: the slowdown is the together time over the slower stage alone
    slower = max(st["truth_ns"]["median"], st["bank_ns"]["median"])
    assert res["pipeline_stages_together_slowdown"] == pytest.approx(
        st["together_ns"]["median"] / slower, rel=1e-12)
    assert res["pipeline_efficiency_limit_here"] == pytest.approx(
        1.0 / res["pipeline_stages_together_slowdown"], rel=1e-12)
    assert 0 < res["pipeline_efficiency"] < 3 and pipe["cpu_s"]["median"] > 0
    # bank / floor: the median of the adjacent pairs' ratios; the rows' ratio beside it
    pairs = res["ratio_bank_to_floor_pairs"]
    assert pairs["n"] == 11 and res["ratio_bank_to_floor_pair_samples"] == 5_000
    assert res["ratio_bank_to_floor"] == pytest.approx(float(np.median(pairs["values"])), rel=1e-12)
    assert res["ratio_bank_to_floor_rows"] == pytest.approx(
        res["bank_ns_per_sample"] / res["floor_ns_per_sample"], rel=1e-12)
    expected = {"floor", "bank", "floor_e1", "bank_e1", "ctypes_call", "bank_api_call", "casadi",
                "casadi_e1", "numpy", "numpy_e1", "filterpy", "filterpy_e1"}
    assert set(res["methods"]) == expected
    for key, m in res["methods"].items():
        if key.startswith("filterpy") and not m["available"]:
            assert "filterpy" in m["reason"]          # only the optional peer may be missing
            continue
        assert m["available"], (key, m["reason"])
        c_loop = key in ("floor", "bank", "floor_e1", "bank_e1")
        assert m["ns_per_sample"]["n"] == res["repeats" if c_loop else "python_repeats"]
        assert m["steps_timed"] == res["n_samples" if c_loop else "n_python_steps"]
        if key != "bank":
            assert m["agreement"] is not None and m["agreement"]["ok"], (key, m["agreement"])
    # the floor and E1 runs are compared over every sample, the per-step peers over their slice
    assert res["methods"]["floor"]["agreement"]["over_samples"] == res["n_samples"]
    assert res["methods"]["numpy"]["agreement"]["over_samples"] == res["n_python_steps"]
    names = [t["name"] for t in res["targets"]]
    assert names == ["ratio_bank_to_floor", "ratio_filterpy_to_bank",
                     "ratio_filterpy_e1_step_to_bank", "pipeline_x_realtime",
                     "pipeline_efficiency", "study_cli_s", "study_cli_recording_s", "regenerate_compile_s",
                     "study_100s_peak_rss_mb", "ratio_export_to_bank"]
    for t in res["targets"]:
        assert t["met"] in (True, False, None)
    # --quick runs a 1 s study: the 10 s and 100 s targets are reported as not checked
    by_name = {t["name"]: t for t in res["targets"]}
    assert by_name["study_cli_s"]["met"] is None
    assert by_name["study_100s_peak_rss_mb"]["met"] is None
    assert res["study_100s_peak_rss_mb"] is None and res["memory"]["peak_rss_mb"] > 0
    assert isinstance(res["regenerate"]["matches_committed"], bool)   # `generate --check` is CI's
    assert math.isfinite(res["regenerate_compile_s"]) and res["pipeline"]["diagnosis"] == "none"


@needs_cc
def test_quick_bench_prints_the_tables(quick_run):
    proc, out = quick_run
    text = proc.stdout
    for needle in ("hand-written C floor, C loop", "generated bank, C loop",
                   "ctypes call of bank_run per sample", "numpy EKF per step",
                   "casadi.Function (external) per step", "x real time",
                   "bank within 1.3x of the hand-written floor",
                   "all methods agree with the generated bank", f"wrote {out}"):
        assert needle in text, needle


@needs_cc
def test_floor_skips_missing_measurements_like_the_bank():
    """The hand-written floor and the generated bank on data with drop-outs of every channel."""
    from runtime.engine.bank import Bank
    from runtime.bench.measure import agreement, bench_data
    from runtime.bench.peers import floor_bank
    from runtime.engine.truth import Truth

    bank = Bank("eha")
    u, y = bench_data(4000, bank, Truth(bank.manifest["truth"]))
    y = y.copy()
    y[500:800, 1] = np.nan          # pressure lost: E1 uses x only, E3 predicts
    y[1500:1600, 0] = np.nan        # LVDT lost: E1 uses pm only, E2 predicts
    y[2500, :] = np.nan             # both: every estimator predicts
    y[3000:3900:37, 0] = np.nan
    u = u.copy()
    u[1200:1210] = np.nan           # a missing input sample is held
    z, P, nis, _ = floor_bank(bank).run(u, y, decimate=1, keep_P=True)
    ref = bank.run(u, y, decimate=1)
    assert agreement(z, ref.z, P, ref.P)["ok"]
    np.testing.assert_array_equal(np.isnan(nis), np.isnan(ref.nis))
    np.testing.assert_array_equal(nis[2500], 0.0)
    ok = ~np.isnan(ref.nis)
    np.testing.assert_allclose(nis[ok], ref.nis[ok], rtol=1e-8, atol=1e-12)


def test_agreement_measures_scaled_states_and_standardised_covariances():
    from runtime.bench.measure import agreement, rel_cov, rel_state

    z_ref = np.array([[1.0, 1e-6, -2.0]])
    assert rel_state(z_ref + [[1e-9, 1e-12, 0.0]], z_ref) == pytest.approx(1e-9)
    assert rel_state(z_ref + [[0.0, 2e-12, 0.0]], z_ref) == pytest.approx(2e-9)   # 1e-3 floor
    assert rel_state(np.full((1, 3), np.nan), z_ref) == math.inf
    P_ref = np.diag([4.0, 1e-4])
    assert rel_cov(P_ref + [[0, 2e-11], [2e-11, 0]], P_ref) == pytest.approx(1e-9)
    assert agreement(z_ref, z_ref)["ok"] and not agreement(z_ref * 1.1, z_ref)["ok"]


def test_campaign_bounds_come_from_the_campaigns_own_stage_times():
    """The campaign row's bounds, by hand: the pool's compiled loops spread over its workers,
    the bank's part at the floor, and the loops' CPU on two workers against one."""
    from runtime.bench.campaign import campaign_bounds, format_campaign
    ex = {"serial": {"executor": "serial", "workers": 1, "wall_s": 80.0, "runs_s": 75.0,
                     "cpu_ms_per_run": 75.0, "stage_cpu_ms_per_run": {"truth": 20.0, "bank": 50.0}},
          "pool": {"executor": "process-pool", "workers": 2, "wall_s": 42.0, "runs_s": 41.0,
                   "cpu_ms_per_run": 81.0, "stage_cpu_ms_per_run": {"truth": 22.0, "bank": 55.0}},
          "dask": None}
    row = {"available": True, "file": "examples/x.toml", "runs": 1000, "samples": 50_001_000,
           "load_average_before": [0.1], "load_average_after": [1.9], "executors": ex,
           "dask_reason": "not installed"}
    b = campaign_bounds(row, 1.25)
    assert b["compiled_s"] == pytest.approx(1000 * 77.0 / 2 / 1000)          # 38.5 s
    assert b["floor_s"] == pytest.approx(1000 * (22.0 + 55.0 / 1.25) / 2 / 1000)   # 33.0 s
    assert b["contention"] == pytest.approx(77.0 / 70.0)
    assert b["efficiency_limit"] == pytest.approx(70.0 / 77.0)
    assert campaign_bounds(row, None)["floor_s"] is None
    row["bounds"] = b
    text = "\n".join(format_campaign(row))
    assert "22.0 + 55.0 ms of CPU per run, 38.5 s for the 1,000 runs on 2 workers" in text
    assert "33.0 s with the bank at the hand-written floor" in text
    assert "the best efficiency two workers reach here is about 0.91" in text
    # run_info from before the stage times: no bounds, and the row still prints
    old = {k: (None if v is None else {**v, "stage_cpu_ms_per_run": None}) for k, v in ex.items()}
    assert campaign_bounds({**row, "executors": old}, 1.25) is None
    assert "bound here" not in "\n".join(format_campaign({**row, "executors": old, "bounds": None}))
