"""``ehafdd tune``: a first bank configuration from the observability report and the faults to
detect; on the EMA of ``examples/models/ema.py`` its five fault studies are right on it (final
verdict and first alarm), and the tuning's rules hold on its numbers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from modelgen.analysis.tuning import FALSE_ALARM_K, FOLLOW_MARGIN, first_tuning
from modelgen.cli import resolve_model
from modelgen.errors import ModelSpecError

REPO = Path(__file__).resolve().parents[2]
EMA = REPO / "examples/models/ema.py"
STUDIES = {"fault-free": None, "encoder-failure": "encoder", "current-failure": "current",
           "winding-fault": "winding", "friction-fault": "friction"}


def _cli(args, env):
    return subprocess.run([sys.executable, "-m", "runtime", *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=600)


@pytest.mark.codegen
def test_the_ema_is_right_on_its_first_tuning(tmp_path):
    env = dict(os.environ, EHAFDD_GENERATED_DIR=str(tmp_path / "gen"))
    assert _cli(["generate", "--model", EMA, "--out", tmp_path / "gen"], env).returncode == 0
    out = tmp_path / "ema.toml"
    # the studies' magnitudes: R 1.6 x, b 2.5 x
    r = _cli(["tune", "--model", EMA, "--fault", "winding=0.6,friction=1.5", "--out", out], env)
    assert r.returncode == 0, r.stderr
    assert "E3 is quiet" in r.stdout
    cfg = tomllib.loads(out.read_text())
    assert cfg["residuals"]["threshold"] == {"R": 0.3, "b": 0.75}     # half of each magnitude
    assert cfg["residuals"]["quiet"]["R"] == ["E2", "E3"]
    for name, fault in STUDIES.items():
        r = _cli(["study", REPO / f"examples/models/ema-{name}.toml", "--config", out,
                  "--out", tmp_path / name, "--no-figures", "--no-recording"], env)
        assert r.returncode == 0, r.stderr
        res = json.loads((tmp_path / name / "result.json").read_text())
        assert res["correct"] and not res["false_alarm"], (name, res["diagnosis"])
        assert res["diagnosis"] == (fault or "none") and res["first_alarm"] == fault, name


def test_rules_on_a_report():
    """The rules of modelgen.analysis.tuning on a hand-made report of the EMA's shape."""
    spec = resolve_model(str(EMA))
    crlb = {"E1": (0.002, 0.005, 0.02, 0.03), "E2": (0.002, 0.006, 0.26, 0.54),
            "E3": (0.1, 0.013, 5.4, 1.9)}
    rep = {"short_window_s": 0.05, "estimators": {
        e: {"crlb_rel_std": {"winding": a, "friction": b},
            "crlb_rel_std_short_window": {"winding": c, "friction": d}}
        for e, (a, b, c, d) in crlb.items()}}
    cfg, why = first_tuning(spec, rep, {"winding": 0.6, "friction": 1.5})
    # E3's run-window CRLB of R (0.1) is not a follower's, so it does not raise the threshold
    assert cfg["residuals"]["threshold"]["R"] == 0.3
    assert cfg["residuals"]["quiet"] == {"R": ["E2", "E3"], "b": ["E2", "E3"]}
    assert all(crlb[e][2] > FOLLOW_MARGIN * 0.3 for e in ("E2", "E3"))
    assert cfg["filter"]["E3"]["q_rate"]["R"] < cfg["filter"]["q_rate"]["R"]
    assert cfg["residuals"]["settle_s"] == 0.05 and any("E3 is quiet" in w for w in why)
    # a follower too noisy for the magnitude: the threshold rises and the report says why
    rep["estimators"]["E1"]["crlb_rel_std"]["winding"] = 0.2
    cfg, why = first_tuning(spec, rep, {"winding": 0.6})
    assert cfg["residuals"]["threshold"]["R"] == pytest.approx(FALSE_ALARM_K * 0.2)
    assert any("below what the data resolve" in w for w in why)
    with pytest.raises(ModelSpecError, match="'wind' is not a fault or parameter"):
        first_tuning(spec, rep, {"wind": 0.6})
