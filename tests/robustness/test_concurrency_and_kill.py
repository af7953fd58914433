"""The compile cache under concurrency, and nothing lost when a study is killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def clean_env(**overrides):
    env = {k: v for k, v in os.environ.items() if k != "EHAFDD_GENERATED_DIR"}
    env.update(overrides)
    return env

PROBE = """
import sys, numpy as np
from runtime.engine.bank import Bank
b = Bank('eha')
n = 2000
t = np.arange(n) * 1e-5
u = (3e-3 * np.sin(18 * t))[:, None]
y = np.column_stack([7e-3 * np.sin(18 * t - 0.3), 2e6 * np.sin(18 * t)])
r = b.run(u, y, keep_P=False)
print(b.library_path, repr(float(r.x[-1, 0, 3])))
"""


@pytest.mark.slow
def test_eight_processes_on_a_cold_cache(tmp_path):
    env = clean_env(EHAFDD_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", PROBE], cwd=REPO, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(8)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    lines = {o[0].strip() for o in outs}
    assert len(lines) == 1                                  # same library, same numbers
    files = sorted(os.listdir(tmp_path / "cache"))
    assert not [f for f in files if f.endswith(".tmp")]     # no half-written file left
    assert sum(f.endswith(".so") for f in files) == 1


def _kill_study(tmp_path, out, delay, env):
    p = subprocess.Popen([sys.executable, "-m", "runtime", "study",
                          str(tmp_path / "long.toml"), "--out", str(out)], cwd=REPO, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    p.send_signal(signal.SIGKILL)
    p.wait()


@pytest.mark.slow
def test_killed_study_leaves_complete_outputs_or_none(tmp_path):
    (tmp_path / "long.toml").write_text('name = "long"\nduration_s = 3.0\nseed = 2\n'
                                        '[[fault]]\ntarget = "lvdt"\nmode = "zero"\nstart_s = 1.0\n')
    env = clean_env(EHAFDD_CACHE_DIR=os.environ.get("EHAFDD_CACHE_DIR", str(tmp_path / "c")))
    rng = np.random.default_rng(7)
    for i, delay in enumerate(rng.uniform(0.2, 3.0, size=4)):
        out = tmp_path / f"out{i}"
        _kill_study(tmp_path, out, float(delay), env)
        if out.exists():       # complete: result.json, recording and figure all there
            res = json.loads((out / "result.json").read_text())
            assert (out / "recording.csv").is_file() and (out / "long.png").is_file()
            assert res["diagnosis"] == "lvdt"
        # else: nothing was published, which is the other allowed outcome
        r = subprocess.run([sys.executable, "-m", "runtime", "study", str(tmp_path / "long.toml"),
                            "--out", str(out), "--no-figures"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert json.loads((out / "result.json").read_text())["diagnosis"] == "lvdt"
        assert not list(tmp_path.glob(f".out{i}.partial-*"))    # the killed run's stage is gone


def test_rerun_into_an_existing_folder_replaces_the_result(tmp_path, cli):
    out = tmp_path / "o"
    (tmp_path / "a.toml").write_text('name = "a"\nduration_s = 0.2\nseed = 1\n')
    assert cli(["study", str(tmp_path / "a.toml"), "--out", str(out), "--no-figures"]).returncode == 0
    (out / "notes.txt").write_text("mine")
    first = json.loads((out / "result.json").read_text())
    (tmp_path / "a.toml").write_text('name = "a"\nduration_s = 0.3\nseed = 1\n')
    assert cli(["study", str(tmp_path / "a.toml"), "--out", str(out), "--no-figures"]).returncode == 0
    second = json.loads((out / "result.json").read_text())
    assert first["samples"] == 20001 and second["samples"] == 30001
    assert (out / "notes.txt").read_text() == "mine"        # a user's file is left alone
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]
