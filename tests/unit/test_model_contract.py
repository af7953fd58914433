"""The naming contract between a model and its truth, checked by ``ehafdd generate``.

Each mismatch class the runtime would meet only later (a study that cannot find a column, a
fault target the truth does not know, a parameter whose schedule starts elsewhere than the
bank's nominal) is refused at generate, with a message naming the field and the fix; a correct
pair (every shipped one, the example files) passes.
"""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pytest

from modelgen.contract import check_pair
from modelgen.errors import ModelSpecError
from modelgen.models import get_model, load_model_file, shipped_models, truth_model
from modelgen.spec import Constant, Quantity
from modelgen.truth import Sensor, TruthSpec
from runtime.cli import main

ROOT = Path(__file__).resolve().parents[2]
EMA = ROOT / "examples" / "models" / "ema.py"


def _ema():
    model = load_model_file(EMA)[0]
    return model, truth_model(model.truth)


def _replace_sensor(truth: TruthSpec, which: str, **changes) -> TruthSpec:
    return dataclasses.replace(truth, sensors=tuple(
        dataclasses.replace(s, **changes) if s.column == which else s for s in truth.sensors))


def test_every_shipped_pair_and_the_examples_keep_the_contract():
    for name in shipped_models():
        spec = get_model(name)
        warnings = check_pair(spec, truth_model(spec.truth))
        # eha_flow's flow gain is not scheduled by eha_truth: reported, not refused
        assert all("does not schedule 'kq'" in w for w in warnings), (name, warnings)
    for f in ("my_eha.py", "renamed_eha.py", "ema.py"):
        for spec in load_model_file(ROOT / "examples" / "models" / f):
            assert check_pair(spec, truth_model(spec.truth)) == []


@pytest.mark.parametrize("case, match", [
    ("column", r"ema\.measurements\.theta: no sensor column 'theta' in truth 'ema_truth'"),
    ("sensor", r"ema\.measurements\.i\.sensor: 'current', but truth 'ema_truth' names the "
               r"sensor of column 'i' 'amps'"),
    ("unit", r"ema\.measurements\.i\.unit: 'A', but truth 'ema_truth' records column 'i' in 'mA'"),
    ("input", r"ema\.inputs\.V: not a sensor column of truth 'ema_truth' .* nor its reference"),
    ("input_sensor", r"ema\.inputs\.V\.sensor: 'voltage', but truth 'ema_truth' names the "
                     r"sensor of column 'V' 'drive'"),
    ("schedule_nominal", r"ema_truth\.scheduled\.R: no constant R_nom in ema_truth\.constants"),
    ("schedule_value", r"ema\.parameters\.b\.nominal: b_nom = 0\.8 .* starts 'b' from "
                       r"b_nom = 1\.6"),
    ("schedule_unit", r"ema\.parameters\.R\.unit: 'ohm', but truth 'ema_truth' schedules 'R' "
                      r"in 'mohm'"),
    ("controller_T", r"ema_truth\.T: the truth's controller samples at 0\.0002 s but model "
                     r"'ema' at T = 0\.0001 s"),
    ("controller_input", r"ema_truth\.controller: its output 'V' is read by no sensor"),
])
def test_each_mismatch_is_refused_naming_the_field(case, match):
    model, truth = _ema()
    if case == "column":
        truth = dataclasses.replace(
            truth, feedback="angle", sensors=tuple(
                dataclasses.replace(s, column="angle") if s.column == "theta" else s
                for s in truth.sensors),
            sensors_fn=lambda s: {"angle": s.theta, "i": s.i, "V": s.V})
    elif case == "sensor":
        truth = _replace_sensor(truth, "i", target="amps")
    elif case == "unit":
        truth = _replace_sensor(truth, "i", unit="mA")
    elif case == "input":
        truth = dataclasses.replace(
            _replace_sensor(truth, "V", column="u_drive"),
            sensors_fn=lambda s: {"theta": s.theta, "i": s.i, "u_drive": s.V})
    elif case == "input_sensor":
        truth = _replace_sensor(truth, "V", target="drive")
    elif case == "schedule_nominal":
        truth = dataclasses.replace(truth, constants=tuple(
            c for c in truth.constants if c.name != "R_nom"))
    elif case == "schedule_value":
        truth = dataclasses.replace(truth, constants=tuple(
            dataclasses.replace(c, value=1.6) if c.name == "b_nom" else c
            for c in truth.constants))
    elif case == "schedule_unit":
        truth = dataclasses.replace(truth, scheduled=(Quantity("R", "mohm"),) + truth.scheduled[1:])
    elif case == "controller_T":
        truth = dataclasses.replace(truth, T=2e-4)
    elif case == "controller_input":
        # the drive's voltage is not recorded: the truth's sensors read theta and i only
        truth = dataclasses.replace(
            truth, sensors=truth.sensors[:2],
            sensors_fn=lambda s: {"theta": s.theta, "i": s.i})
    with pytest.raises(ModelSpecError, match=match):
        check_pair(model, truth)


def test_feedback_must_be_a_sensor_column():
    _, truth = _ema()
    with pytest.raises(ModelSpecError, match=r"ema_truth\.feedback: 'angle' is not a sensor "
                                             "column"):
        dataclasses.replace(truth, feedback="angle")


def test_a_parameter_the_truth_does_not_schedule_is_a_warning():
    model, truth = _ema()
    truth = dataclasses.replace(truth, scheduled=truth.scheduled[:1])    # R only
    (w,) = check_pair(model, truth)
    assert w.startswith("ema.parameters.b: truth 'ema_truth' does not schedule 'b'")
    assert "'friction' fault cannot be simulated" in w


MISMATCHED = """
import dataclasses, importlib.util, sys
spec = importlib.util.spec_from_file_location("ema_base", {ema!r})
ema = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ema)

def truth():
    t = ema.truth()
    return dataclasses.replace(t, sensors=tuple(
        dataclasses.replace(s, target="encoder_1") if s.target == "encoder" else s
        for s in t.sensors))

MODELS = {{"ema": ema.model}}
TRUTHS = {{"ema_truth": truth}}
"""


def test_generate_refuses_a_mismatched_pair_with_one_line(tmp_path, capsys):
    f = tmp_path / "ema_bad.py"
    f.write_text(textwrap.dedent(MISMATCHED.format(ema=str(EMA))))
    for extra in ([], ["--out", str(tmp_path / "gen")]):
        assert main(["generate", "--model", str(f), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0
        assert ("ema.measurements.theta.sensor: 'encoder', but truth 'ema_truth' names the sensor "
                "of column 'theta' 'encoder_1'; use the same name in both") in err
    assert not (tmp_path / "gen").exists()


def test_generate_refuses_a_truth_that_is_declared_nowhere(tmp_path, capsys):
    f = tmp_path / "lost.py"
    f.write_text("import dataclasses, importlib.util\n"
                 f"spec = importlib.util.spec_from_file_location('e', {str(EMA)!r})\n"
                 "e = importlib.util.module_from_spec(spec); spec.loader.exec_module(e)\n"
                 "def model():\n    return dataclasses.replace(e.model(), truth='ema_truht')\n")
    assert main(["generate", "--model", str(f), "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err
    assert "ema.truth: truth model 'ema_truht': expected one of" in err
    assert "declare it in TRUTHS of the model file" in err


def test_a_constant_outside_the_contract_is_not_checked():
    """Constants the pair shares by name may differ (the truth is the plant, the model its
    estimate): only the scheduled parameters' nominals must agree."""
    model, truth = _ema()
    truth = dataclasses.replace(truth, constants=tuple(
        dataclasses.replace(c, value=c.value * 1.1) if c.name == "k_s" else c
        for c in truth.constants) + (Constant("extra", 1.0, "1", "unused"),))
    assert check_pair(model, truth) == []
    assert isinstance(truth.sensors[0], Sensor)
