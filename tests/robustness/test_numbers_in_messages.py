"""Error messages print numbers as numbers (``5e-05``, ``inf``), never as Python reprs of numpy
scalars (``np.float64(5e-05)``): recordings that trigger each message, and numpy values handed
to the parsers that check numbers."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.cli import main
from runtime.errors import RecordingError, ScenarioError, shown
from runtime.io.campaign_file import parse_campaign
from runtime.io.recording import read_recording
from runtime.io.scenario import parse_scenario

T = 1e-5


def write(path, t, rows):
    lines = ["t,i_c,x,pm"] + [f"{a!r},{b},{c},{d}" for a, (b, c, d) in zip(t, rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_shown_prints_numbers_as_numbers():
    assert shown(np.float64(5e-05)) == "5e-05"
    assert shown(np.float64(np.inf)) == "inf"
    assert shown(np.int64(3)) == "3"
    assert shown((np.float64(0.5), 2)) == "(0.5, 2)"
    assert shown(np.array([1.5, np.nan])) == "[1.5, nan]"
    assert shown("ofset") == "'ofset'" and shown(True) == "True" and shown(None) == "None"


@pytest.mark.parametrize("case, needle", [
    ("period", "sample period 1.5e-05 s (median time step) differs from the model's T = 1e-05 s"),
    ("unsorted", "(t = 1e-05 s after 2e-05 s)"),
])
def test_recording_messages_print_numbers(tmp_path, capsys, case, needle):
    n = 50
    t = [float(k * T) for k in range(n)]
    rows = [(0.001, 0.002, 1e6)] * n
    if case == "period":
        t = [float(k * 1.5 * T) for k in range(n)]     # not an integer multiple of T
    elif case == "inf":
        rows = rows[:10] + [(0.001, float("inf"), 1e6)] + rows[11:]
    elif case == "huge":
        rows = rows[:10] + [(0.001, 0.002, 1e13)] + rows[11:]
    elif case == "unsorted":
        t[3] = T
        t[2] = 2 * T
    path = write(tmp_path / f"{case}.csv", t, rows)
    with pytest.raises(RecordingError) as exc:
        read_recording(path, ["i_c", "x", "pm"], T)
    msg = str(exc.value)
    assert needle in msg and "np." not in msg and "float64" not in msg
    # and the command line says the same, exit 2
    assert main(["diagnose", str(path), "--out", str(tmp_path / "o"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "np.float64" not in err


def test_numpy_values_in_scenario_and_campaign_dicts():
    """A scenario or campaign built in Python with numpy values gets numbers in its messages."""
    with pytest.raises(ScenarioError) as exc:
        parse_scenario({"duration_s": np.float64(-0.5), "seed": 1}, "s")
    assert "got -0.5" in str(exc.value) and "np." not in str(exc.value)
    with pytest.raises(ScenarioError) as exc:
        parse_campaign({"seed": 1, "duration_s": np.float64(np.inf), "fault_free": {"runs": 1}})
    assert "got inf" in str(exc.value) and "np." not in str(exc.value)


def test_model_side_messages_print_numbers():
    """modelgen has its own helper (the packages import nothing of each other): a model file
    whose T is a numpy number gets it printed as a number."""
    import dataclasses

    from modelgen.errors import ModelSpecError
    from modelgen.errors import shown as model_shown
    from modelgen.models import MODELS
    from modelgen.spec import validate

    assert model_shown(np.float64(-1e-5)) == "-1e-05"
    with pytest.raises(ModelSpecError) as exc:           # the spec validates when built
        validate(dataclasses.replace(MODELS["eha"](), T=np.float64(-1e-5)))
    assert "got -1e-05" in str(exc.value) and "np." not in str(exc.value)
