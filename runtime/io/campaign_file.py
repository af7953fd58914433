"""Campaign files: what a Monte Carlo campaign runs (TOML; schema in docs/campaigns.md), and
its plan -- one scenario per run, every draw from one numpy ``SeedSequence`` of the campaign seed.

Every field is validated (an error names it and the fix); the fault targets come from the
model's manifests (:func:`runtime.io.scenario.fault_catalogue`), and every drawn scenario is
validated by :func:`runtime.io.scenario.parse_scenario` when the file is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehafdd import validate

from ..errors import ManifestError, ScenarioError
from .plant import draw_plant, parse_plant_draws
from .scenario import PAPER_COMMAND, _is_bank_folder, fault_catalogue, parse_scenario
from .tomlio import read_toml

MAX_RUNS = 1_000_000
TOP_KEYS = ("name", "description", "seed", "duration_s", "model", "bank",
            "target_false_alarms_per_hour", "command", "fault_free", "fault", "plant",
            "calibration")
CALIBRATION_KEYS = ("duration_s", "command", "seed")
MAX_UNITS = 10_000
FAULT_KEYS = ("name", "target", "mode", "runs", "start_s", "value", "scale", "ramp_s", "feedback",
              "command", "subset")
COMMAND_KEYS = ("offset_deg", "amplitude_deg", "omega_rad_s")
COMMAND_DEFAULT = PAPER_COMMAND.as_dict()


# -- the campaign file ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """A drawn quantity: fixed (``lo == hi``), uniform on [lo, hi], log-uniform, or a choice."""

    lo: float
    hi: float
    log: bool = False
    choice: tuple[float, ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        """One value drawn from the range with ``rng``: a choice, uniform, or log-uniform.

        Every range consumes exactly one draw, fixed or not, so adding or fixing one quantity
        does not move the draws of the others.
        """
        u = float(rng.random())                # one draw per quantity, fixed or not
        if self.choice:
            return float(self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)])
        if self.lo == self.hi:
            return self.lo
        if self.log:
            return float(self.lo * math.exp(u * math.log(self.hi / self.lo)))
        return float(self.lo + u * (self.hi - self.lo))

    def as_json(self):
        """The range as written to ``campaign.json``: a number when fixed, else ``{choice}`` or
        ``{min, max, log}``."""
        if self.choice:
            return {"choice": list(self.choice)}
        if self.lo == self.hi:
            return self.lo
        return {"min": self.lo, "max": self.hi, "log": self.log}


@dataclass(frozen=True)
class Group:
    """Runs of one kind: a fault class (target, mode, drawn magnitude and start), or fault-free."""

    name: str
    runs: int
    target: str | None = None
    mode: str | None = None
    start_s: Range | None = None
    value: Range | None = None
    scale: Range | None = None
    ramp_s: Range | None = None
    feedback: bool = False
    command: dict | None = None           # name -> Range
    subset: str | None = None
    where: str = "fault_free"             # the table it came from, for error messages


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file: its seeded fault groups, command ranges and plant draws.

    ``groups`` hold the fault families and run counts, ``command`` maps each command quantity to
    its :class:`Range`; ``plant`` and ``drift`` are the ``[plant]`` and ``[plant.drift]`` draws
    (:class:`runtime.io.plant.PlantDraw`), ``units`` the fleet size (0: a plant drawn per run) and
    ``calibration`` the fleet's per-unit calibration (None: none). ``bank`` is the bank
    configuration's path (None: the model's default). Built by :func:`parse_campaign`.
    """

    name: str
    seed: int
    duration_s: float
    model: str
    bank: str | None                      # bank configuration path (None: the model's default)
    target_false_alarms_per_hour: float
    command: dict                         # name -> Range
    groups: tuple[Group, ...]
    description: str = ""
    source: str = "<dict>"
    plant: tuple = ()                     # runtime.io.plant.PlantDraw per [plant] key
    units: int = 0                        # [plant] units: a fleet (0: a plant drawn per run)
    drift: tuple = ()                     # [plant.drift]: PlantDraw per key, drawn per run
    calibration: "Calibration | None" = None

    @property
    def n_runs(self) -> int:
        """Total number of runs over all groups."""
        return sum(g.runs for g in self.groups)


@dataclass(frozen=True)
class Calibration:
    """``[calibration]``: each unit of a fleet is calibrated once, before its runs, on a
    fault-free recording of it (``duration_s`` with ``command``, noise ``seed``)."""

    duration_s: float
    command: dict                         # offset_deg, amplitude_deg, omega_rad_s (numbers)
    seed: int

    def as_json(self) -> dict:
        """The ``[calibration]`` table as written to ``campaign.json``."""
        return {"duration_s": self.duration_s, "command": dict(self.command), "seed": self.seed}


def _err(msg: str) -> ScenarioError:
    return ScenarioError(msg)


def _number(where: str, v, *, positive=False, nonneg=False) -> float:
    """A finite number: :func:`ehafdd.validate.number`."""
    return validate.number(where, v, ScenarioError, positive=positive, nonneg=nonneg)


def _integer(where: str, v, lo: int = 0) -> int:
    """An integer >= ``lo``: :func:`ehafdd.validate.integer`."""
    return validate.integer(where, v, ScenarioError, lo=lo)


def _keys(where: str, table, allowed) -> dict:
    """A table with keys among ``allowed``: :func:`ehafdd.validate.table`."""
    return validate.table(where, table, ScenarioError, allowed)


def parse_range(where: str, v, *, positive=False, nonneg=False) -> Range:
    """A number, ``[min, max]`` (uniform), ``{min, max, log = true}`` or ``{choice = [...]}``."""
    num = (lambda w, x: _number(w, x, positive=positive, nonneg=nonneg))
    if isinstance(v, list):
        if len(v) != 2:
            raise _err(f"{where}: expected a number or [min, max], got a list of {len(v)}")
        lo, hi = num(f"{where}[0]", v[0]), num(f"{where}[1]", v[1])
        log = False
    elif isinstance(v, dict):
        _keys(where, v, ("min", "max", "log", "choice"))
        if "choice" in v:
            if set(v) != {"choice"} or not isinstance(v["choice"], list) or not v["choice"]:
                raise _err(f"{where}.choice: expected a non-empty list of numbers (and no "
                           "other key)")
            ch = tuple(num(f"{where}.choice[{i}]", x) for i, x in enumerate(v["choice"]))
            return Range(min(ch), max(ch), False, ch)
        for k in ("min", "max"):
            if k not in v:
                raise _err(f"{where}.{k}: missing (a range table needs min and max)")
        lo, hi = num(f"{where}.min", v["min"]), num(f"{where}.max", v["max"])
        log = v.get("log", False)
        if not isinstance(log, bool):
            raise _err(f"{where}.log: expected true or false, got {log!r}")
        if log and not lo > 0:
            raise _err(f"{where}.min: a log-uniform range needs min > 0, got {lo}")
    else:
        lo = hi = num(where, v)
        log = False
    if hi < lo:
        raise _err(f"{where}: min {lo} is above max {hi}")
    return Range(lo, hi, log)


def _command(where: str, table, base: dict) -> dict:
    _keys(where, table, COMMAND_KEYS)
    out = dict(base)
    for k, v in table.items():
        out[k] = parse_range(f"{where}.{k}", v, nonneg=(k != "offset_deg"))
    return out


def parse_campaign(data: dict, source: str = "<dict>") -> Campaign:
    """Validate a campaign dict (as read from TOML); errors name the field."""
    w = source
    if not isinstance(data, dict):
        raise _err(f"{w}: expected a table of campaign keys, got {data!r}")
    for k in data:
        if k not in TOP_KEYS:
            raise _err(f"{w}: {k}: unknown key; expected one of {', '.join(TOP_KEYS)}")
    name = data.get("name", Path(source).stem if source != "<dict>" else "campaign")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise _err(f"{w}: name: expected a non-empty string without slashes, got {name!r}")
    if "seed" not in data:
        raise _err(f"{w}: seed: missing (required: the campaign seed every run is drawn from)")
    seed = _integer(f"{w}: seed", data["seed"])
    duration = _number(f"{w}: duration_s", data.get("duration_s", 0.5), positive=True)
    if duration > 3600:
        raise _err(f"{w}: duration_s: {duration} s is longer than the 3600 s a run may last")
    model = data.get("model", "eha")
    if not isinstance(model, str) or not (model.isidentifier() or _is_bank_folder(model)):
        raise _err(f"{w}: model: expected a model name, got {model!r}")
    bank = data.get("bank")
    if bank is not None:
        if not isinstance(bank, str) or not bank:
            raise _err(f"{w}: bank: expected the path of a bank configuration TOML, got {bank!r}")
        p = Path(bank)
        if not p.is_absolute() and source != "<dict>":
            p = Path(source).parent / p
        bank = str(p)
    rate = _number(f"{w}: target_false_alarms_per_hour",
                   data.get("target_false_alarms_per_hour", 1.0), positive=True)
    base = {k: Range(v, v) for k, v in COMMAND_DEFAULT.items()}
    command = _command(f"{w}: command", data.get("command", {}), base)
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise _err(f"{w}: description: expected a string")
    groups = []
    ff = _keys(f"{w}: fault_free", data.get("fault_free", {}), ("runs", "command"))
    n_ff = _integer(f"{w}: fault_free.runs", ff.get("runs", 0))
    if n_ff:
        groups.append(Group("fault-free", n_ff,
                            command=_command(f"{w}: fault_free.command", ff.get("command", {}),
                                             command)))
    raw = data.get("fault", [])
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise _err(f"{w}: fault: expected [[fault]] tables, got {raw!r}")
    names = {"fault-free"}
    for i, f in enumerate(raw):
        fw = f"{w}: fault[{i}]"
        _keys(fw, f, FAULT_KEYS)
        for req in ("target", "mode", "runs", "start_s"):
            if req not in f:
                raise _err(f"{fw}.{req}: missing (required)")
        target, mode = f["target"], f["mode"]
        try:
            targets = fault_catalogue(model).targets
        except ManifestError as exc:
            raise _err(f"{w}: model: {exc}") from None
        if target not in targets:
            raise _err(f"{fw}.target: expected one of the fault targets of model {model!r}: "
                       f"{', '.join(targets)}; got {target!r}")
        runs = _integer(f"{fw}.runs", f["runs"], 1)
        start = parse_range(f"{fw}.start_s", f["start_s"], nonneg=True)
        if start.hi >= duration:
            raise _err(f"{fw}.start_s: up to {start.hi} s is not before the end of a run "
                       f"(duration_s = {duration}); start the fault earlier or run longer")
        value = parse_range(f"{fw}.value", f["value"]) if "value" in f else None
        scale = parse_range(f"{fw}.scale", f["scale"]) if "scale" in f else None
        ramp = parse_range(f"{fw}.ramp_s", f["ramp_s"], positive=True) if "ramp_s" in f else None
        if ramp is not None and mode != "ramp":
            raise _err(f"{fw}.ramp_s: only a parameter ramp (mode = 'ramp') has a ramp duration")
        if mode == "ramp" and ramp is None:
            raise _err(f"{fw}.ramp_s: a ramp needs ramp_s (seconds from start to the final value)")
        feedback = f.get("feedback", False)
        if not isinstance(feedback, bool):
            raise _err(f"{fw}.feedback: expected true or false, got {feedback!r}")
        subset = f.get("subset")
        if subset is not None and (not isinstance(subset, str) or not subset.isidentifier()):
            raise _err(f"{fw}.subset: expected a short identifier such as 'paper', got {subset!r}")
        gname = f.get("name", f"{target}-{mode}")
        if not isinstance(gname, str) or not gname:
            raise _err(f"{fw}.name: expected a non-empty string, got {gname!r}")
        if gname in names:
            if "name" in f:
                raise _err(f"{fw}.name: {gname!r} is used by another group; names must be unique")
            k = 2
            while f"{gname}-{k}" in names:
                k += 1
            gname = f"{gname}-{k}"
        names.add(gname)
        groups.append(Group(gname, runs, target, mode, start, value, scale, ramp, feedback,
                            _command(f"{fw}.command", f.get("command", {}), command), subset,
                            f"fault[{i}]"))
    n = sum(g.runs for g in groups)
    if n == 0:
        raise _err(f"{w}: no runs: give [fault_free] runs = N and/or [[fault]] tables with runs")
    if n > MAX_RUNS:
        raise _err(f"{w}: {n} runs is more than the {MAX_RUNS} a campaign may hold; split it")
    plant_table = data.get("plant")
    units, drift = 0, ()
    if isinstance(plant_table, dict):
        plant_table = dict(plant_table)
        if "unit" in plant_table:
            raise _err(f"{w}: plant.unit: unknown key; the number of a fleet's actuators is "
                       "units = N")
        if "units" in plant_table:
            units = _integer(f"{w}: plant.units", plant_table.pop("units"), 1)
            if units > MAX_UNITS:
                raise _err(f"{w}: plant.units: {units} units is more than the {MAX_UNITS} a "
                           "fleet may hold")
        if "drift" in plant_table:
            if not units:
                raise _err(f"{w}: plant.drift: a drift is the day-to-day change of a fleet's "
                           "units; give [plant] units = N")
            drift = parse_plant_draws(f"{w}: plant.drift", plant_table.pop("drift"), parse_range)
            for d in drift:
                if not d.rel:
                    raise _err(f"{w}: plant.drift.{d.name}: a drift is relative: write "
                               f"{d.name} = {{ rel = [lo, hi] }}")
    plant = parse_plant_draws(f"{w}: plant", plant_table, parse_range)
    calibration = None
    if "calibration" in data:
        cw = f"{w}: calibration"
        c = _keys(cw, data["calibration"], CALIBRATION_KEYS)
        if not units:
            raise _err(f"{cw}: calibration is per unit of a fleet: give [plant] units = N")
        cd = _number(f"{cw}.duration_s", c.get("duration_s", 1.0), positive=True)
        if cd > 60:
            raise _err(f"{cw}.duration_s: {cd} s is longer than the 60 s a calibration "
                       "recording may last")
        cc = _keys(f"{cw}.command", c.get("command", {}), COMMAND_KEYS)
        ccmd = {k: _number(f"{cw}.command.{k}", cc.get(k, COMMAND_DEFAULT[k])) for k in COMMAND_KEYS}
        calibration = Calibration(cd, ccmd, _integer(f"{cw}.seed", c.get("seed", seed + 1)))
    camp = Campaign(name, seed, duration, model, bank, rate, command, tuple(groups), desc, source,
                    plant, units, drift, calibration)
    plan_runs(camp)                            # every drawn scenario must be valid: check now
    return camp


def load_campaign(path: str | Path, model: str | Path | None = None) -> Campaign:
    """Read and validate a campaign TOML file (:func:`parse_campaign`).

    ``model`` (a generated model's name or folder) replaces the file's ``model``: the drawn
    scenarios are checked against its fault targets.

    Raises
    ------
    ScenarioError
        The file is missing, unreadable, not TOML or not a valid campaign (the message names the
        field and the fix).
    """
    data = read_toml(path, ScenarioError)
    if model is not None:
        data = {**data, "model": str(model)}
    return parse_campaign(data, str(path))


# -- the plan: one scenario per run, all drawn from the campaign seed -----------------------------

def run_seeds(seed: int, index: int) -> tuple[np.random.Generator, int]:
    """The draw generator and the noise seed of run ``index`` (independent streams).

    Run ``i`` owns ``SeedSequence(seed, spawn_key=(i,))``; its first child draws the scenario
    (start, magnitude, command), its second gives the truth's noise seed.  Nothing depends on
    which worker runs it or in what order.
    """
    draw, noise = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(2)
    rng = np.random.Generator(np.random.PCG64(draw))
    noise_seed = int(noise.generate_state(1, np.uint64)[0] >> np.uint64(1))
    return rng, noise_seed


def _plan_one(camp: Campaign, g: Group, index: int) -> dict:
    rng, noise_seed = run_seeds(camp.seed, index)
    spec = {"run": index, "group": g.name, "subset": g.subset, "target": g.target,
            "mode": g.mode, "seed": noise_seed}
    fault = None
    if g.target is not None:
        start = g.start_s.draw(rng)
        fault = {"target": g.target, "mode": g.mode, "start_s": start}
        if g.value is not None:
            fault["value"] = g.value.draw(rng)
        if g.scale is not None:
            fault["scale"] = g.scale.draw(rng)
        if g.ramp_s is not None:
            fault["end_s"] = min(start + g.ramp_s.draw(rng), camp.duration_s)
        if g.feedback:
            fault["feedback"] = True
    command = {k: g.command[k].draw(rng) for k in COMMAND_KEYS}
    spec["scenario"] = {"name": f"{camp.name}-{index:05d}", "duration_s": camp.duration_s,
                        "seed": noise_seed, "model": camp.model, "command": command,
                        "fault": [fault] if fault else []}
    if camp.units:                             # a fleet: the run's unit, its plant and the drift
        unit = int(rng.integers(camp.units))
        spec["unit"] = unit
        table = combine_drift(unit_plant(camp, unit), draw_plant(camp.drift, rng))
        if table:
            spec["scenario"]["plant"] = table
    elif camp.plant:                           # drawn after the command: other draws unchanged
        spec["scenario"]["plant"] = draw_plant(camp.plant, rng)
    return spec


def unit_plant(camp: Campaign, unit: int) -> dict:
    """The ``[plant]`` table of unit ``unit`` of a fleet, drawn from its own stream
    (``SeedSequence(seed, spawn_key=(2**32, unit))``): the same whatever the runs are."""
    ss = np.random.SeedSequence(camp.seed, spawn_key=(2 ** 32, unit))
    return draw_plant(camp.plant, np.random.Generator(np.random.PCG64(ss)))


def combine_drift(unit: dict, drift: dict) -> dict:
    """A unit's plant with a run's relative drift on top: ``{rel = r}`` and a drift ``d`` give
    ``{rel = (1 + r)(1 + d) - 1}``; a value ``v`` gives ``v (1 + d)``; absent, ``{rel = d}``."""
    out = dict(unit)
    for name, d in drift.items():
        dr = d["rel"]
        base = out.get(name)
        if base is None:
            out[name] = {"rel": dr}
        elif isinstance(base, dict):
            out[name] = {"rel": (1.0 + base["rel"]) * (1.0 + dr) - 1.0}
        else:
            out[name] = base * (1.0 + dr)
    return out


def plan_runs(camp: Campaign) -> list[dict]:
    """Every run of the campaign: index, group, noise seed and the scenario dict (validated)."""
    plan, i = [], 0
    for g in camp.groups:
        for _ in range(g.runs):
            spec = _plan_one(camp, g, i)
            try:
                parse_scenario(spec["scenario"], f"run {i}")
            except ScenarioError as exc:
                raise _err(f"{camp.source}: {g.where} ({g.name!r}): run {i} draws an invalid "
                           f"scenario: {exc}") from None
            plan.append(spec)
            i += 1
    return plan
