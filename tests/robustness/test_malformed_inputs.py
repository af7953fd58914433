"""Bad input never gives a traceback: property-based malformed scenario, bank-configuration,
model and recording files (well over 1,000 cases in all).  Each must exit 2 with a message naming
the field or line, and leave the output folder unwritten."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runtime.cli import main

SETTINGS = settings(max_examples=350, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(d: dict) -> str:
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {toml_value(v)}")
    for k, v in tables:
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{a} = {toml_value(b)}" for a, b in v.items()]
        else:
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{a} = {toml_value(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


BASE = {"name": "s", "duration_s": 0.05, "seed": 1,
        "command": {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0},
        "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.02}]}
BAD_NUMBERS = st.sampled_from([-1.0, 0.0, float("nan"), float("inf"), -float("inf"), 1e308, -5])
WRONG_TYPES = st.sampled_from(["x", True, [1, 2], {"a": 1}])
IDENT = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)


@st.composite
def bad_scenarios(draw):
    d = {k: (dict(v) if isinstance(v, dict) else [dict(x) for x in v] if isinstance(v, list) else v)
         for k, v in BASE.items()}
    kind = draw(st.sampled_from(["unknown_key", "duration", "duration_type", "target", "mode",
                                 "start_past_end", "start_negative", "command_key", "command_type",
                                 "missing_field", "value_missing", "value_type", "seed",
                                 "huge_command", "feedback_type", "two_faults", "end_before"]))
    f = d["fault"][0]
    if kind == "unknown_key":
        d[draw(IDENT.filter(lambda s: s not in BASE and s != "model" and s != "description"))] = 1
    elif kind == "duration":
        d["duration_s"] = draw(st.sampled_from([-1.0, 0.0, float("nan"), float("inf"), 1e308]))
    elif kind == "duration_type":
        d["duration_s"] = draw(WRONG_TYPES)
    elif kind == "target":
        f["target"] = draw(IDENT.filter(lambda s: s not in ("lvdt", "pressure", "current",
                                                            "flex_seal", "bulk_modulus")))
    elif kind == "mode":
        f["mode"] = draw(IDENT.filter(lambda s: s not in ("zero", "stuck", "bias", "gain",
                                                          "drift", "noise", "dropout")))
    elif kind == "start_past_end":
        f["start_s"] = draw(st.floats(min_value=0.05, max_value=1e6))
    elif kind == "start_negative":
        f["start_s"] = draw(st.sampled_from([-1.0, float("nan"), -float("inf")]))
    elif kind == "command_key":
        d["command"][draw(IDENT.filter(lambda s: s not in ("offset_deg", "amplitude_deg",
                                                           "omega_rad_s")))] = 1.0
    elif kind == "command_type":
        d["command"][draw(st.sampled_from(["offset_deg", "amplitude_deg", "omega_rad_s"]))] = \
            draw(WRONG_TYPES)
    elif kind == "missing_field":
        del f[draw(st.sampled_from(["target", "mode", "start_s"]))]
    elif kind == "value_missing":
        f["mode"] = draw(st.sampled_from(["bias", "drift", "noise"]))
    elif kind == "value_type":
        f["mode"] = "bias"
        f["value"] = draw(WRONG_TYPES)
    elif kind == "seed":
        d["seed"] = draw(st.sampled_from([-1, 1.5, "one", True]))
    elif kind == "huge_command":
        d["command"]["amplitude_deg"] = draw(st.sampled_from([1e6, -1.0, float("nan")]))
    elif kind == "feedback_type":
        f["feedback"] = draw(st.sampled_from(["yes", 1, 0.0]))
    elif kind == "two_faults":
        d["fault"].append(dict(f))
    elif kind == "end_before":
        f["end_s"] = draw(st.floats(min_value=-1.0, max_value=0.02))
    return kind, to_toml(d)


def run_cli(args, capsys):
    rc = main(args)
    err = capsys.readouterr().err
    return rc, err


@SETTINGS
@given(case=bad_scenarios())
def test_malformed_scenarios(tmp_path_factory, capsys, case):
    kind, text = case
    d = tmp_path_factory.mktemp("sc")
    (d / "s.toml").write_text(text)
    rc, err = run_cli(["study", str(d / "s.toml"), "--out", str(d / "out"), "--no-figures"], capsys)
    assert rc == 2, (kind, text, err)
    assert "s.toml" in err and "Traceback" not in err
    assert any(w in err for w in ("expected", "missing", "unknown", "must", "not valid", "needs",
                                  "longer", "one fault", "give value", "fed-back sensor",
                                  "out of range", "not before", "within")), (kind, err)
    assert not (d / "out").exists()


@st.composite
def bad_configs(draw):
    kind = draw(st.sampled_from(["top_key", "filter_key", "state_name", "negative", "nan",
                                 "type", "model", "estimator_key", "threshold", "residual_key"]))
    name = draw(st.sampled_from(["q_rate", "p0_std", "r_std"]))
    if kind == "top_key":
        d = {draw(IDENT.filter(lambda s: s not in ("model", "filter", "residuals"))): 1}
    elif kind == "filter_key":
        d = {"filter": {draw(IDENT.filter(lambda s: s not in ("q_rate", "p0_std", "r_std", "x0"))): {}}}
    elif kind == "state_name":
        d = {"filter": {name: {draw(IDENT.filter(lambda s: s not in ("x", "v", "Pm", "Ksd", "beta", "pm"))): 1.0}}}
    elif kind == "negative":
        d = {"filter": {"q_rate": {"x": draw(st.floats(max_value=-1e-9, allow_nan=False))}}}
    elif kind == "nan":
        d = {"filter": {"p0_std": {"v": draw(st.sampled_from([float("nan"), float("inf")]))}}}
    elif kind == "type":
        d = {"filter": {name: draw(WRONG_TYPES.filter(lambda v: not isinstance(v, dict)))}}
    elif kind == "model":
        d = {"model": draw(IDENT.filter(lambda s: s != "eha"))}
    elif kind == "estimator_key":
        d = {"filter": {"E2": {draw(IDENT.filter(lambda s: s not in ("q_rate", "p0_std", "r_std", "x0"))): {}}}}
    elif kind == "threshold":
        d = {"residuals": {"threshold": {"Ksd": draw(st.sampled_from([-0.1, 0.0, "a", float("nan")]))}}}
    else:
        d = {"residuals": {draw(IDENT.filter(lambda s: len(s) > 2)): 1.0}}
    return kind, to_toml(d)


@SETTINGS
@given(case=bad_configs())
def test_malformed_bank_configurations(tmp_path_factory, capsys, repo, case):
    kind, text = case
    d = tmp_path_factory.mktemp("cf")
    (d / "bank.toml").write_text(text)
    rc, err = run_cli(["study", str(repo / "examples/paper/fault-free.toml"), "--out",
                       str(d / "out"), "--config", str(d / "bank.toml")], capsys)
    assert rc == 2, (kind, text, err)
    assert "bank.toml" in err and "Traceback" not in err
    assert not (d / "out").exists()


@st.composite
def bad_recordings(draw):
    kind = draw(st.sampled_from(["missing_column", "duplicate_t", "unsorted", "period", "empty",
                                 "header_only", "text", "fields", "nan_time",
                                 "duplicate_header"]))
    n = draw(st.integers(min_value=3, max_value=30))
    rows = [[k * 1e-5, 1e-3, 1e-3, 1e6] for k in range(n)]
    header = ["t", "i_c", "x", "pm"]
    i = draw(st.integers(min_value=1, max_value=n - 1))
    if kind == "missing_column":
        drop = draw(st.sampled_from([1, 2, 3]))
        header.pop(drop)
        rows = [r[:drop] + r[drop + 1:] for r in rows]
    elif kind == "duplicate_t":
        rows[i][0] = rows[i - 1][0]
    elif kind == "unsorted":
        rows[i][0], rows[i - 1][0] = rows[i - 1][0], rows[i][0]
    elif kind == "period":
        scale = draw(st.sampled_from([1.5, 0.5, 1.01, 3.7]))   # 2.0 x T is a valid rate now
        rows = [[k * 1e-5 * scale] + r[1:] for k, r in enumerate(rows)]
    elif kind == "empty":
        return kind, ""
    elif kind == "header_only":
        return kind, ",".join(header) + "\n"
    elif kind == "text":
        rows[i][draw(st.integers(1, 3))] = draw(st.sampled_from(["abc", "1e", "--", "0x1g"]))
    elif kind == "fields":
        rows[i] = rows[i] + [1.0]
    elif kind == "nan_time":
        rows[i][0] = float("nan")
    elif kind == "duplicate_header":
        header[3] = "x"
    text = ",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"
    return kind, text


@SETTINGS
@given(case=bad_recordings())
def test_malformed_recordings(tmp_path_factory, capsys, case):
    kind, text = case
    d = tmp_path_factory.mktemp("rec")
    (d / "r.csv").write_text(text)
    rc, err = run_cli(["diagnose", str(d / "r.csv"), "--out", str(d / "out"), "--no-figures"],
                      capsys)
    assert rc == 2, (kind, text[:200], err)
    assert "r.csv" in err and "Traceback" not in err
    assert not (d / "out").exists()


MODEL_BODIES = [
    "def model(:\n",                                         # syntax error
    "raise RuntimeError('boom')\n",                          # raises at import
    "MODELS = 3\n",                                          # wrong type
    "def model():\n    return 42\n",                         # not a ModelSpec
    "x = 1\n",                                               # declares nothing
    "import nonexistent_module_xyz\n",                       # import error
    "from modelgen.models.eha import make_eha\nimport dataclasses\n"
    "def model():\n    s = make_eha('bad')\n    return dataclasses.replace(s, T=-1.0)\n",
    "from modelgen.models.eha import make_eha, STATES\nimport dataclasses\n"
    "def model():\n    s = make_eha('bad2')\n"
    "    st = (dataclasses.replace(STATES[0], scale=0.0),) + STATES[1:]\n"
    "    return dataclasses.replace(s, states=st)\n",
    "from modelgen.models.eha import make_eha, BANK\nfrom modelgen.spec import Estimator\n"
    "import dataclasses\ndef model():\n    s = make_eha('bad3')\n"
    "    return dataclasses.replace(s, bank=(Estimator('E9', ('speed',)),))\n",
    "from modelgen.models.eha import make_eha\nimport dataclasses\n"
    "def model():\n    s = make_eha('bad4')\n"
    "    return dataclasses.replace(s, dynamics=lambda s: {'x': s.v, 'v': s.nope, 'Pm': s.Pm})\n",
    "from modelgen.models.eha import make_eha\nimport dataclasses\n"
    "def model():\n    s = make_eha('bad5')\n"
    "    return dataclasses.replace(s, dynamics=lambda s: {'x': s.v})\n",
    "from modelgen.models.eha import make_eha\nimport dataclasses\n"
    "def model():\n    s = make_eha('bad6')\n"
    "    return dataclasses.replace(s, dynamics=lambda s: {'x': 'v', 'v': s.v, 'Pm': s.Pm})\n",
]


@pytest.mark.parametrize("body", MODEL_BODIES)
def test_malformed_model_files(tmp_path, capsys, body):
    (tmp_path / "m.py").write_text(body)
    rc, err = run_cli(["generate", "--model", str(tmp_path / "m.py"), "--out",
                       str(tmp_path / "gen")], capsys)
    assert rc == 2, (body, err)
    assert "m.py" in err or "bad" in err
    # an error of the user's code shows the user's frames only; never ours (the CLI's, modelgen's)
    frames = [line for line in err.splitlines() if line.lstrip().startswith('File "')]
    assert all(str(tmp_path / "m.py") in f for f in frames), frames
    assert ("Traceback" in err) == bool(frames)
    assert not (tmp_path / "gen").exists()


CAMPAIGN = {"name": "c", "seed": 1, "duration_s": 0.2, "model": "eha",
            "command": {"offset_deg": [0.4, 0.6], "amplitude_deg": 0.5, "omega_rad_s": 18.0},
            "fault_free": {"runs": 1},
            "fault": [{"target": "lvdt", "mode": "zero", "runs": 1, "start_s": [0.05, 0.1]}]}


@st.composite
def bad_campaigns(draw):
    import copy
    d = copy.deepcopy(CAMPAIGN)
    f = d["fault"][0]
    kind = draw(st.sampled_from(["top_key", "seed", "duration", "runs", "range_order",
                                 "range_len", "range_type", "target", "mode", "start_past_end",
                                 "fault_key", "command_key", "fault_free_key", "model"]))
    if kind == "top_key":
        d[draw(IDENT.filter(lambda s: s not in CAMPAIGN and s not in (
            "description", "bank", "target_false_alarms_per_hour", "detectors")))] = 1
    elif kind == "seed":
        d["seed"] = draw(st.sampled_from([-1, 1.5, "x", True]))
    elif kind == "duration":
        d["duration_s"] = draw(st.sampled_from([-1.0, 0.0, float("nan"), "1", 1e9]))
    elif kind == "runs":
        f["runs"] = draw(st.sampled_from([-1, 0.5, "two", float("nan")]))
    elif kind == "range_order":
        f["start_s"] = [0.1, 0.05]
    elif kind == "range_len":
        f["start_s"] = [0.05, 0.1, 0.15]
    elif kind == "range_type":
        d["command"]["amplitude_deg"] = draw(st.sampled_from(["a", [1, "b"], {"min": 1}]))
    elif kind == "target":
        f["target"] = draw(IDENT.filter(lambda s: s not in ("lvdt", "pressure", "current",
                                                            "flex_seal", "bulk_modulus")))
    elif kind == "mode":
        f["mode"] = draw(IDENT.filter(lambda s: s not in ("zero", "stuck", "bias", "gain",
                                                          "drift", "noise", "dropout")))
    elif kind == "start_past_end":
        f["start_s"] = draw(st.floats(min_value=0.2, max_value=1e3))
    elif kind == "fault_key":
        f[draw(IDENT.filter(lambda s: s not in ("target", "mode", "runs", "start_s", "value",
                                                "scale", "ramp_s", "end_s", "subset", "name",
                                                "feedback", "command")))] = 1
    elif kind == "command_key":
        d["command"][draw(IDENT.filter(lambda s: s not in ("offset_deg", "amplitude_deg",
                                                           "omega_rad_s")))] = 1.0
    elif kind == "fault_free_key":
        d["fault_free"][draw(IDENT.filter(lambda s: s != "runs" and s != "command"))] = 1
    else:
        d["model"] = draw(st.sampled_from(["no_such_model", 3]))
    return kind, to_toml(d)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=bad_campaigns())
def test_malformed_campaigns(tmp_path_factory, capsys, case):
    kind, text = case
    d = tmp_path_factory.mktemp("camp")
    (d / "c.toml").write_text(text)
    rc, err = run_cli(["campaign", str(d / "c.toml"), "--out", str(d / "out"), "--workers", "1"],
                      capsys)
    assert rc in (1, 2), (kind, text, err)     # 1 only for an unknown model (nothing generated)
    assert "Traceback" not in err and err.strip(), (kind, err)
    if kind != "model":
        assert rc == 2 and "c.toml" in err, (kind, err)
    assert not (d / "out").exists() or not any((d / "out").iterdir()), kind
