"""Scenario files: what a fault study simulates (TOML; the schema is in the README).

Every field is validated; an error names the field, what was expected and what was found, e.g.
``fault[0].mode: expected one of zero, stuck, bias, gain, drift, noise; got 'ofset'``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ManifestError, ScenarioError
from .plant import PlantSpec, parse_plant, plant_vector
from .tomlio import read_toml

SENSOR_TARGETS = ("lvdt", "pressure", "current", "pressure_1", "pressure_2")
PARAMETER_TARGETS = ("flex_seal", "bulk_modulus", "leakage")
SENSOR_MODES = ("zero", "stuck", "bias", "gain", "drift", "noise", "dropout")
PARAMETER_MODES = ("step", "ramp")
NEEDS_VALUE = {"bias": "value", "drift": "value", "noise": "value"}


@dataclass(frozen=True)
class Command:
    """Nozzle angle command ``offset + amplitude * sin(omega t)`` in degrees."""

    offset_deg: float = 0.5
    amplitude_deg: float = 0.5
    omega_rad_s: float = 18.0


@dataclass(frozen=True)
class Fault:
    """One fault.  ``value`` is SI; ``scale`` a gain factor or a multiple of nominal."""

    target: str
    mode: str
    start_s: float
    value: float | None = None
    scale: float | None = None
    end_s: float | None = None
    feedback: bool = False

    @property
    def is_sensor(self) -> bool:
        return self.target in SENSOR_TARGETS


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    seed: int = 1
    model: str = "eha"
    command: Command = Command()
    faults: tuple[Fault, ...] = ()
    description: str = ""
    source: str = field(default="<dict>", compare=False)
    plant: PlantSpec = PlantSpec()        # the simulated plant's differences from the model

    @property
    def fault_start_s(self) -> float | None:
        return min((f.start_s for f in self.faults), default=None)

    def expected(self) -> str:
        """The diagnosis a correct bank gives: the single fault's target, or none."""
        if not self.faults:
            return "none"
        if len({f.target for f in self.faults}) == 1:
            return self.faults[0].target
        return "multiple"


def _num(where: str, value, *, positive=False, nonneg=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    if integer and not isinstance(value, int):
        raise ScenarioError(f"{where}: expected an integer, got {value!r}")
    v = value if integer else float(value)
    if not integer and not math.isfinite(v):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    if positive and not v > 0:
        raise ScenarioError(f"{where}: expected a positive number, got {value!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"{where}: expected a number >= 0, got {value!r}")
    if abs(v) > 1e300:
        raise ScenarioError(f"{where}: value {value!r} is out of range")
    return v


def _keys(where: str, table: dict, allowed: tuple[str, ...]):
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table, got {table!r}")
    for k in table:
        if k not in allowed:
            raise ScenarioError(f"{where}: unknown key {k!r}; expected one of {', '.join(allowed)}")


def _fault(where: str, d: dict, duration: float) -> Fault:
    _keys(where, d, ("target", "mode", "start_s", "value", "scale", "end_s", "feedback"))
    for req in ("target", "mode", "start_s"):
        if req not in d:
            raise ScenarioError(f"{where}.{req}: missing (required)")
    target = d["target"]
    if target not in SENSOR_TARGETS + PARAMETER_TARGETS:
        raise ScenarioError(f"{where}.target: expected one of "
                            f"{', '.join(SENSOR_TARGETS + PARAMETER_TARGETS)}; got {target!r}")
    sensor = target in SENSOR_TARGETS
    modes = SENSOR_MODES if sensor else PARAMETER_MODES
    mode = d["mode"]
    if mode not in modes:
        raise ScenarioError(f"{where}.mode: expected one of {', '.join(modes)} for target "
                            f"{target!r}; got {mode!r}")
    start = _num(f"{where}.start_s", d["start_s"], nonneg=True)
    if start >= duration:
        raise ScenarioError(f"{where}.start_s: {start} s is not before the end of the run "
                            f"(duration_s = {duration}); start the fault earlier or run longer")
    value = _num(f"{where}.value", d["value"]) if "value" in d else None
    scale = _num(f"{where}.scale", d["scale"]) if "scale" in d else None
    if value is not None and scale is not None:
        raise ScenarioError(f"{where}: give value or scale, not both")
    end = _num(f"{where}.end_s", d["end_s"]) if "end_s" in d else None
    if end is not None and end <= start:
        raise ScenarioError(f"{where}.end_s: must be after start_s ({start}); got {end}")
    feedback = d.get("feedback", False)
    if not isinstance(feedback, bool):
        raise ScenarioError(f"{where}.feedback: expected true or false, got {feedback!r}")
    if feedback and target != "lvdt":
        raise ScenarioError(f"{where}.feedback: only an lvdt fault can corrupt the controller's "
                            f"feedback; got target {target!r}")
    if sensor:
        if mode in NEEDS_VALUE and value is None:
            raise ScenarioError(f"{where}.value: mode {mode!r} needs a value in SI "
                                f"({'m, Pa or A' if mode == 'bias' else 'm/s, Pa/s or A/s' if mode == 'drift' else 'noise std, m, Pa or A'})")
        if mode == "gain" and value is None and scale is None:
            raise ScenarioError(f"{where}.scale: mode 'gain' needs scale (the gain factor)")
        if mode in ("zero", "stuck", "dropout") and (value is not None or scale is not None):
            raise ScenarioError(f"{where}: mode {mode!r} takes no value or scale")
        if mode == "noise" and value is not None and value < 0:
            raise ScenarioError(f"{where}.value: a noise std must be >= 0, got {value}")
    else:
        if value is None and scale is None:
            raise ScenarioError(f"{where}: a {target} fault needs value (new value in SI) or "
                                "scale (multiple of nominal)")
        new = value if value is not None else scale
        if not new > 0:
            raise ScenarioError(f"{where}.{'value' if value is not None else 'scale'}: the new "
                                f"{target} value must be positive, got {new}")
        if mode == "ramp" and end is None:
            raise ScenarioError(f"{where}.end_s: a ramp needs end_s (when the final value is reached)")
        if mode == "step" and end is not None:
            raise ScenarioError(f"{where}.end_s: a step has no end_s (use mode = 'ramp')")
    return Fault(target, mode, start, value, scale, end, feedback)


def parse_scenario(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a scenario dict (as read from TOML)."""
    where = source
    _keys(where, data, ("name", "description", "duration_s", "seed", "model", "command", "fault",
                        "plant"))
    if "duration_s" not in data:
        raise ScenarioError(f"{where}: duration_s: missing (required, seconds)")
    duration = _num(f"{where}: duration_s", data["duration_s"], positive=True)
    if duration > 3600:
        raise ScenarioError(f"{where}: duration_s: {duration} s is longer than the 3600 s a study "
                            "may run; split it")
    name = data.get("name", Path(source).stem if source != "<dict>" else "scenario")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise ScenarioError(f"{where}: name: expected a non-empty string without slashes, got {name!r}")
    seed = _num(f"{where}: seed", data.get("seed", 1), nonneg=True, integer=True)
    model = data.get("model", "eha")
    if not isinstance(model, str) or not model.isidentifier():
        raise ScenarioError(f"{where}: model: expected a model name, got {model!r}")
    cmd = data.get("command", {})
    _keys(f"{where}: command", cmd, ("offset_deg", "amplitude_deg", "omega_rad_s"))
    command = Command(
        offset_deg=_num(f"{where}: command.offset_deg", cmd.get("offset_deg", 0.5)),
        amplitude_deg=_num(f"{where}: command.amplitude_deg", cmd.get("amplitude_deg", 0.5), nonneg=True),
        omega_rad_s=_num(f"{where}: command.omega_rad_s", cmd.get("omega_rad_s", 18.0), nonneg=True),
    )
    if abs(command.offset_deg) + command.amplitude_deg > 90:
        raise ScenarioError(f"{where}: command: |offset_deg| + amplitude_deg must stay within 90 deg")
    faults_raw = data.get("fault", [])
    if isinstance(faults_raw, dict):
        faults_raw = [faults_raw]
    if not isinstance(faults_raw, list):
        raise ScenarioError(f"{where}: fault: expected [[fault]] tables, got {faults_raw!r}")
    faults = tuple(_fault(f"{where}: fault[{i}]", f, duration) for i, f in enumerate(faults_raw))
    seen = set()
    for i, f in enumerate(faults):
        if f.target in seen:
            raise ScenarioError(f"{where}: fault[{i}].target: a second fault on {f.target!r}; "
                                "one fault per target")
        seen.add(f.target)
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ScenarioError(f"{where}: description: expected a string")
    plant = parse_plant(f"{where}: plant", data.get("plant"))
    if plant:
        _check_plant_names(plant, model, where)
    return Scenario(name, duration, seed, model, command, faults, desc, source, plant)


def _check_plant_names(plant: PlantSpec, model: str, where: str) -> None:
    """Check ``[plant]`` against the truth of ``model`` now, when its manifest can be read (the
    study checks it again against the truth it runs)."""
    from .loader import load_manifest
    try:
        truth = load_manifest(load_manifest(model, verify=False)["truth"], verify=False)
    except (ManifestError, KeyError):
        return                                   # reported by the study, which needs the model
    plant_vector(plant, truth, f"{where}: plant")


def load_scenario(path: str | Path) -> Scenario:
    return parse_scenario(read_toml(path, ScenarioError), str(path))
