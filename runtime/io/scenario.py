"""Scenario files: what a fault study simulates (TOML; the schema is in docs/files.md).

Every field is validated; an error names the field, what was expected and what was found, e.g.
``fault[0].mode: expected one of zero, stuck, bias, gain, drift, noise; got 'ofset'``.  Which fault
targets and modes exist is not known here: it is read from the manifests of the scenario's bank
and of its truth model (:func:`fault_catalogue`), so a model with other sensors or faults needs
no change of this module.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

from ehafdd import validate
from ehafdd.command import PAPER_COMMAND, Command

from ..contract.loader import load_manifest, truth_ref
from ..errors import ManifestError, ScenarioError
from .plant import PlantSpec, parse_plant, plant_vector
from .tomlio import read_toml

NEEDS_VALUE = ("bias", "drift", "noise")      # sensor modes that need a value (truth's semantics)
TAKES_NOTHING = ("zero", "stuck", "dropout")


@dataclass(frozen=True)
class FaultCatalogue:
    """The fault targets a bank and its truth can simulate, from their manifests.

    ``sensors`` maps each sensor target of the truth to its SI unit; ``sensor_modes`` are the
    truth's sensor fault modes; ``feedback`` is the sensor whose reading the truth's controller
    feeds back (a fault on it may also corrupt the loop); ``process`` maps each process fault of
    the bank that the truth can schedule to its parameter; ``process_modes`` how it may change.
    """

    model: str
    sensors: dict
    sensor_modes: tuple[str, ...]
    feedback: str | None
    process: dict
    process_modes: tuple[str, ...]

    @property
    def targets(self) -> tuple[str, ...]:
        """Every fault target: the sensors, then the process faults."""
        return tuple(self.sensors) + tuple(self.process)


@functools.lru_cache(maxsize=64)
def fault_catalogue(model: str) -> FaultCatalogue:
    """The catalogue of ``model``'s bank and truth (manifests read once per process)."""
    bank = load_manifest(model, verify=False)
    if not bank.get("truth"):
        raise ScenarioError(f"model {model!r} names no truth model; a fault study needs one "
                            "(declare truth= in its spec and regenerate)")
    truth = load_manifest(truth_ref(model, bank), verify=False)
    sensors = {s["target"]: s["unit"] for s in truth["sensors"]}
    feedback = next((s["target"] for s in truth["sensors"] if s["column"] == truth.get("feedback")),
                    None)
    scheduled = {s["name"] for s in truth["scheduled"]}
    process = {f["name"]: f["parameter"] for f in bank["faults"]
               if f["kind"] == "process" and f["parameter"] in scheduled}
    return FaultCatalogue(model, sensors, tuple(truth["fault_modes"]), feedback, process,
                          tuple(truth.get("schedule_modes", ("step", "ramp"))))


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
    kind: str = "sensor"          # "sensor" or "process", from the model's fault catalogue

    @property
    def is_sensor(self) -> bool:
        """Whether the fault is on a sensor (else it is a process fault on a parameter)."""
        return self.kind == "sensor"


@dataclass(frozen=True)
class Scenario:
    """A validated fault scenario: what one seeded study simulates.

    ``duration_s`` of the ``command`` against the truth of ``model`` with noise ``seed``;
    ``faults`` as the file lists them (none: a fault-free run); ``plant`` the simulated plant's
    differences from the model (``[plant]``). ``source`` names the file (not compared). Built by
    :func:`parse_scenario` or :func:`load_scenario`.
    """

    name: str
    duration_s: float
    seed: int = 1
    model: str = "eha"
    command: Command = PAPER_COMMAND
    faults: tuple[Fault, ...] = ()
    description: str = ""
    source: str = field(default="<dict>", compare=False)
    plant: PlantSpec = PlantSpec()        # the simulated plant's differences from the model

    @property
    def fault_start_s(self) -> float | None:
        """Start of the first fault, s (None in a fault-free scenario)."""
        return min((f.start_s for f in self.faults), default=None)

    def expected(self) -> str:
        """The diagnosis a correct bank gives: the single fault's target, none, or for faults
        of several targets those targets in the order they start, joined by ``+`` (as
        :mod:`runtime.fdi.sequence` names faults that hold together)."""
        if not self.faults:
            return "none"
        order = []
        for f in sorted(self.faults, key=lambda f: f.start_s):
            if f.target not in order:
                order.append(f.target)
        return "+".join(order)


def _num(where: str, value, *, positive=False, nonneg=False, integer=False):
    """A finite number (or an int), in range: :func:`ehafdd.validate.number`."""
    return validate.number(where, value, ScenarioError, positive=positive, nonneg=nonneg,
                           integer=integer, limit=validate.LIMIT)


def _keys(where: str, table: dict, allowed: tuple[str, ...]):
    """A table with keys among ``allowed``: :func:`ehafdd.validate.table`."""
    return validate.table(where, table, ScenarioError, allowed)


def _fault(where: str, d: dict, duration: float, cat: FaultCatalogue) -> Fault:
    _keys(where, d, ("target", "mode", "start_s", "value", "scale", "end_s", "feedback"))
    for req in ("target", "mode", "start_s"):
        if req not in d:
            raise ScenarioError(f"{where}.{req}: missing (required)")
    target = d["target"]
    if not isinstance(target, str) or target not in cat.targets:
        raise ScenarioError(f"{where}.target: expected one of the fault targets of model "
                            f"{cat.model!r}: {', '.join(cat.targets)}; got {target!r}")
    sensor = target in cat.sensors
    modes = cat.sensor_modes if sensor else cat.process_modes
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
    if feedback and target != cat.feedback:
        raise ScenarioError(f"{where}.feedback: only a fault of the fed-back sensor "
                            f"({cat.feedback or 'none in this truth'}) can corrupt the "
                            f"controller's feedback; got target {target!r}")
    if sensor:
        unit = cat.sensors[target]
        if mode in NEEDS_VALUE and value is None:
            what = {"bias": unit, "drift": f"{unit}/s", "noise": f"noise std, {unit}"}[mode]
            raise ScenarioError(f"{where}.value: mode {mode!r} needs a value in SI ({what})")
        if mode == "gain" and value is None and scale is None:
            raise ScenarioError(f"{where}.scale: mode 'gain' needs scale (the gain factor)")
        if mode in TAKES_NOTHING and (value is not None or scale is not None):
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
    return Fault(target, mode, start, value, scale, end, feedback,
                 "sensor" if sensor else "process")


def parse_scenario(data: dict, source: str = "<dict>",
                   catalogue: FaultCatalogue | None = None) -> Scenario:
    """Validate a scenario dict (as read from TOML).

    ``catalogue`` lists the fault targets (default: :func:`fault_catalogue` of the scenario's
    model, read from the generated manifests).
    """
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
    if not isinstance(model, str) or not (model.isidentifier() or _is_bank_folder(model)):
        raise ScenarioError(f"{where}: model: expected a model name, got {model!r}")
    cmd = data.get("command", {})
    _keys(f"{where}: command", cmd, ("offset_deg", "amplitude_deg", "omega_rad_s"))
    p = PAPER_COMMAND
    command = Command(
        offset_deg=_num(f"{where}: command.offset_deg", cmd.get("offset_deg", p.offset_deg)),
        amplitude_deg=_num(f"{where}: command.amplitude_deg",
                           cmd.get("amplitude_deg", p.amplitude_deg), nonneg=True),
        omega_rad_s=_num(f"{where}: command.omega_rad_s", cmd.get("omega_rad_s", p.omega_rad_s),
                         nonneg=True),
    )
    if abs(command.offset_deg) + command.amplitude_deg > 90:
        raise ScenarioError(f"{where}: command: |offset_deg| + amplitude_deg must stay within 90 deg")
    faults_raw = data.get("fault", [])
    if isinstance(faults_raw, dict):
        faults_raw = [faults_raw]
    if not isinstance(faults_raw, list):
        raise ScenarioError(f"{where}: fault: expected [[fault]] tables, got {faults_raw!r}")
    if faults_raw and catalogue is None:
        try:
            catalogue = fault_catalogue(model)
        except ManifestError as exc:
            raise ScenarioError(f"{where}: model: {exc}") from None
    faults = tuple(_fault(f"{where}: fault[{i}]", f, duration, catalogue)
                   for i, f in enumerate(faults_raw))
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


def _is_bank_folder(model: str) -> bool:
    """A generated bank's folder given as the model (a model file's or a variant's, in the
    cache), as the CLI passes it; a scenario file names its model."""
    return ("/" in model or "\\" in model) and (Path(model) / "manifest.json").is_file()


def _check_plant_names(plant: PlantSpec, model: str, where: str) -> None:
    """Check ``[plant]`` against the truth of ``model`` now, when its manifest can be read (the
    study checks it again against the truth it runs)."""
    try:
        truth = load_manifest(truth_ref(model), verify=False)
    except (ManifestError, KeyError):
        return                                   # reported by the study, which needs the model
    plant_vector(plant, truth, f"{where}: plant")


def load_scenario(path: str | Path, model: str | Path | None = None) -> Scenario:
    """Read and validate a scenario TOML file (:func:`parse_scenario`).

    ``model`` (a generated model's name or folder) replaces the file's ``model``: its fault
    targets and truth are the ones the file is checked against.

    Raises
    ------
    ScenarioError
        The file is missing, unreadable, not TOML or not a valid scenario (the message names the
        field and the fix).
    """
    data = read_toml(path, ScenarioError)
    if model is not None:                    # the bank to run instead of the file's model
        data = {**data, "model": str(model)}
    return parse_scenario(data, str(path))
