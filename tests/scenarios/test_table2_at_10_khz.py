"""The paper's Table 2 at 10 kHz (``--sample-period 1e-4``): the truth simulated at its own 10 us
step and sampled every 100 us, the bank generated for 100 us; the same verdict as at 100 kHz and
the delays within 1.5x.  The 10 kHz recording is then diagnosed at 10 kHz (one bank step per
sample, no upsampling), and every setting given in seconds is converted with the new period."""

from __future__ import annotations

import json

import pytest

from modelgen.variant import variant_folder
from runtime.cli import main
from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.paper import paper_cases
from runtime.studies.study import run_study

from cli_support import REPO

CASE = "flex-seal-fault"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("period")
    case = next(c for c in paper_cases() if c["name"] == CASE)
    fast = run_study(parse_scenario(case, CASE), d / "100k", figures=False, recording=False,
                     bank=Bank("eha"))
    assert main(["study", str(REPO / "examples" / "paper" / f"{CASE}.toml"), "--out",
                 str(d / "10k"), "--no-figures", "--sample-period", "1e-4"]) == 0
    slow = json.loads((d / "10k" / "result.json").read_text())
    return fast, slow, d


def test_10_khz_gives_the_100_khz_verdict_within_1_5x(runs):
    fast, slow, _ = runs
    assert slow["diagnosis"] == fast["diagnosis"] == "flex_seal"
    assert slow["signature_text"] == fast["signature_text"]
    assert slow["sample_period"]["T"] == 1e-4 and slow["sample_period"]["discretisation"] == \
        "rk4:1"
    # measured 7.4 / 9.5 ms against 6.7 / 8.1 ms at 100 kHz
    for key in ("detection_time_s", "isolation_time_s"):
        assert fast[key] <= slow[key] * 1.5 and slow[key] <= 1.5 * fast[key], key


def test_the_10_khz_recording_is_diagnosed_at_10_khz(runs, capsys):
    _, slow, d = runs
    rec = d / "10k" / "recording.csv"
    assert main(["diagnose", str(rec), "--out", str(d / "replay"), "--no-figures",
                 "--sample-period", "1e-4", "--fault-start", "0.15"]) == 0
    r = json.loads((d / "replay" / "result.json").read_text())
    assert r["recording_info"]["model_steps_per_sample"] == 1
    assert "model steps per sample" not in capsys.readouterr().err
    # the replay is the study's bank on the study's samples: the same flags, to the sample
    assert r["diagnosis"] == slow["diagnosis"]
    assert r["first_flag_at_s"] == pytest.approx(slow["first_flag_at_s"], abs=1e-9)
    # the 100 kHz bank refuses nothing either: it predicts 10 steps per sample
    assert main(["diagnose", str(rec), "--out", str(d / "replay100"), "--no-figures"]) == 0


def test_settings_in_seconds_are_converted_with_the_period():
    """Persistence, clear, warm-up, settling, dropout and recovery: seconds in the
    configuration, samples at the bank's own T."""
    fast, slow = Bank("eha"), Bank(variant_folder("eha", sample_period=1e-4))
    rc = slow.config.residuals
    assert slow.T == 1e-4
    fs, ss = fast.flag_settings(), slow.flag_settings()
    assert ss["n_on"] == round(rc.persistence_s / 1e-4) == fs["n_on"] // 10
    assert ss["warmup"] == round(rc.warmup_s / 1e-4) == fs["warmup"] // 10
    # q = q_rate^2 T: a tenth of the variance per step of a ten times shorter step
    assert slow.config.q == pytest.approx(10 * fast.config.q)


def test_a_period_the_truth_cannot_sample_is_refused(tmp_path, capsys):
    rc = main(["study", str(REPO / "examples" / "paper" / f"{CASE}.toml"), "--out",
               str(tmp_path / "x"), "--no-figures", "--sample-period", "3.5e-5"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert err.split("error: ")[1].startswith("--sample-period: model '")
    assert "integer multiple of the truth's period (sample period 3e-05 s)" in err
