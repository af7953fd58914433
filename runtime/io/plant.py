"""The simulated plant of a scenario: the ``[plant]`` table, validated against the truth manifest.

A scenario's truth simulation runs, by default, with the truth's nominal constants -- the
estimator's model to the last digit.  ``[plant]`` makes the simulated actuator differ from it:

* any constant of the truth manifest's ``constants``, as a value in SI (``A = 4.4325e-3``) or as
  a relative change from the truth's nominal (``A = { rel = -0.015 }``: 1.5 % smaller);
* any unmodelled effect the truth manifest declares in ``effects`` (for ``eha_truth``:
  ``valve_hz``, ``valve_damping``, ``coulomb_N`` and one ``<sensor>_bits`` per sensor with a
  declared range), as a value; an effect not named stays off (its manifest ``absent`` value).

This module owns the validation (structure first, :func:`parse_plant`; names and values against
a truth manifest, :func:`plant_vector`), the run-time vector ``p`` the truth runs with, and the
record of the plant in ``result.json`` (:func:`plant_record`).  Every name comes from the
manifest: nothing here knows a particular model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError

REL_RANGE = (-0.9, 10.0)        # open interval of a relative change (0.1 .. 11 x nominal)
BITS_RANGE = (4, 32)            # ADC resolutions a quantised sensor may have


def _n(v) -> str:
    """A number as people write it (never ``np.float64(...)``)."""
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else f"{v:.6g}"


@dataclass(frozen=True)
class PlantEntry:
    """One key of ``[plant]``: a value (SI) or a relative change from the truth's nominal."""

    name: str
    value: float | None = None
    rel: float | None = None


@dataclass(frozen=True)
class PlantSpec:
    """The ``[plant]`` table of a scenario (structurally valid; names checked by
    :func:`plant_vector`)."""

    entries: tuple[PlantEntry, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.entries)

    def as_table(self) -> dict:
        """Back to the TOML/dict form (``name = value`` or ``name = { rel = r }``)."""
        return {e.name: (e.value if e.rel is None else {"rel": e.rel}) for e in self.entries}


def _finite(where: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{where}: expected a number (SI) or {{ rel = r }}, got {v!r}")
    x = float(v)
    if not math.isfinite(x) or abs(x) > 1e300:
        raise ScenarioError(f"{where}: expected a finite number, got {v!r}")
    return x


def parse_plant(where: str, table) -> PlantSpec:
    """Check the structure of a ``[plant]`` table: numbers, or ``{ rel = r }`` with r in
    (-0.9, 10).  ``where`` prefixes every message (e.g. ``"scen.toml: plant"``)."""
    if table is None:
        return PlantSpec()
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table of constants and effects, e.g. "
                            f"[plant] A = {{ rel = 0.005 }}; got {table!r}")
    entries = []
    for name in sorted(table):
        v = table[name]
        w = f"{where}.{name}"
        if isinstance(v, dict):
            if set(v) != {"rel"}:
                extra = ", ".join(sorted(set(v) - {"rel"})) or "nothing"
                raise ScenarioError(f"{w}: a relative change is written {{ rel = r }} (e.g. "
                                    f"{{ rel = 0.02 }} for +2 %); got the key(s) {extra}")
            r = _finite(f"{w}.rel", v["rel"])
            if not REL_RANGE[0] < r < REL_RANGE[1]:
                raise ScenarioError(f"{w}.rel: expected a relative change in ({_n(REL_RANGE[0])}, "
                                    f"{_n(REL_RANGE[1])}) (0.1 to 11 x nominal), got {_n(r)}; "
                                    "give 0.02 for +2 %")
            entries.append(PlantEntry(name, rel=r))
        else:
            x = _finite(w, v)
            entries.append(PlantEntry(name, value=v if isinstance(v, int) else x))
    return PlantSpec(tuple(entries))


def _valid_names(truth_manifest: dict) -> tuple[list[str], list[str]]:
    return ([c["name"] for c in truth_manifest["constants"]],
            [e["name"] for e in truth_manifest.get("effects", [])])


def _check_effect(w: str, e: dict, v: float) -> float:
    check = e["check"]
    if check == "bits":
        lo, hi = BITS_RANGE
        if not float(v).is_integer() or not lo <= v <= hi:
            raise ScenarioError(f"{w}: expected an integer number of bits in {lo}..{hi} (the "
                                f"sensor's ADC resolution), got {_n(v)}")
    elif check == "positive" and not v > 0:
        raise ScenarioError(f"{w}: expected a positive value in {e['unit']}, got {_n(v)}; leave "
                            f"it out for {'the model' if e['absent'] == 0 else 'the default'} "
                            f"({e['why']})")
    elif check == "nonneg" and v < 0:
        raise ScenarioError(f"{w}: expected a value >= 0 in {e['unit']}, got {_n(v)}")
    if e.get("maximum") is not None and v > e["maximum"]:
        raise ScenarioError(f"{w}: {_n(v)} {e['unit']} is above the {_n(e['maximum'])} "
                            f"{e['unit']} the truth simulation resolves at its sample period")
    return float(v)


def plant_vector(plant: PlantSpec, truth_manifest: dict, where: str = "plant",
                 base: np.ndarray | None = None) -> np.ndarray:
    """The truth's run-time vector ``p`` (constants, then effects) for ``plant``.

    ``base`` is the vector the table changes (default: the truth's nominal plant, every effect
    off; :class:`runtime.truth.Truth` passes its ``p``, which a caller may have changed); a
    relative change is always from the manifest's nominal.

    Raises
    ------
    ScenarioError
        A name the truth does not have (the valid ones are listed), a relative change of an
        effect or of a constant whose nominal is 0, a value outside 0.1 .. 11 x nominal (a unit
        mistake, usually), an effect value its check refuses, or an effect named without the
        effect it requires.
    """
    constants, effects = _valid_names(truth_manifest)
    cdef = {c["name"]: c for c in truth_manifest["constants"]}
    edef = {e["name"]: e for e in truth_manifest.get("effects", [])}
    p = np.array([c["value"] for c in truth_manifest["constants"]]
                 + [e["absent"] for e in truth_manifest.get("effects", [])], dtype=float)
    if base is not None:
        base = np.asarray(base, dtype=float).ravel()
        if base.size != p.size:
            raise ValueError(f"base: expected {p.size} values (constants and effects of "
                             f"{truth_manifest['model']}), got {base.size}")
        p = base.copy()
    given = {e.name for e in plant.entries}
    for ent in plant.entries:
        w = f"{where}.{ent.name}"
        if ent.name in cdef:
            c = cdef[ent.name]
            nominal = float(c["value"])
            if ent.rel is not None:
                if nominal == 0:
                    raise ScenarioError(f"{w}: the nominal {ent.name} is 0, so a relative change "
                                        f"means nothing; give a value in {c['unit']}")
                value = nominal * (1.0 + ent.rel)
            else:
                value = ent.value
                if nominal != 0:
                    ratio = value / nominal
                    if not 1 + REL_RANGE[0] < ratio < 1 + REL_RANGE[1]:
                        raise ScenarioError(
                            f"{w}: {_n(value)} {c['unit']} is {_n(ratio)} x the nominal "
                            f"{_n(nominal)} {c['unit']}; a plant value must lie within "
                            f"{_n(1 + REL_RANGE[0])} .. {_n(1 + REL_RANGE[1])} x nominal (is it "
                            f"in SI, {c['unit']}?) -- or write {{ rel = r }}")
            p[constants.index(ent.name)] = value
        elif ent.name in edef:
            e = edef[ent.name]
            if ent.rel is not None:
                raise ScenarioError(f"{w}: {ent.name} is an unmodelled effect, not a constant: "
                                    f"give its value in {e['unit']}, not {{ rel = ... }}")
            if e.get("requires") and e["requires"] not in given:
                raise ScenarioError(f"{w}: {ent.name} needs {e['requires']} (without it the "
                                    f"effect is off); add {e['requires']} = ... or remove "
                                    f"{ent.name}")
            p[e["index"]] = _check_effect(w, e, ent.value)
        else:
            raise ScenarioError(
                f"{w}: the truth model {truth_manifest['model']} has no constant or effect "
                f"{ent.name!r}; constants: {', '.join(constants)}; effects: "
                f"{', '.join(effects) or 'none'}")
    return p


def plant_record(plant: PlantSpec, truth_manifest: dict, p: np.ndarray | None = None) -> dict:
    """What ``result.json`` says about the simulated plant: the constants that differ from the
    truth's nominal (value, nominal, relative change, unit) and the effects that are on.

    ``p`` is the vector the truth ran with (default: :func:`plant_vector` of ``plant``).
    """
    p = plant_vector(plant, truth_manifest) if p is None else np.asarray(p, dtype=float)
    consts = {}
    for i, c in enumerate(truth_manifest["constants"]):
        if p[i] != c["value"]:
            consts[c["name"]] = {"value": float(p[i]), "nominal": float(c["value"]),
                                 "rel": (float(p[i] / c["value"] - 1.0) if c["value"] else None),
                                 "unit": c["unit"]}
    given = {e.name for e in plant.entries}
    effects = {}
    edef = {e["name"]: e for e in truth_manifest.get("effects", [])}

    def on(e):
        return e["name"] in given or p[e["index"]] != e["absent"]

    for e in truth_manifest.get("effects", []):
        if on(e) or (e.get("requires") and on(edef[e["requires"]])):
            v = float(p[e["index"]])
            effects[e["name"]] = {"value": int(v) if e["check"] == "bits" else v,
                                  "unit": e["unit"],
                                  "default": e["name"] not in given}
    return {"truth": truth_manifest["model"], "nominal": not consts and not effects,
            "constants": consts, "effects": effects, "table": plant.as_table()}


# -- campaigns: a plant drawn per run ---------------------------------------------------------------

@dataclass(frozen=True)
class PlantDraw:
    """One key of a campaign's ``[plant]``: a drawn value (SI) or a drawn relative change.

    ``quantity`` is a campaign ``Range`` (anything with ``draw(rng) -> float`` and ``as_json()``).
    """

    name: str
    quantity: object
    rel: bool = False


def parse_plant_draws(where: str, table, parse_range) -> tuple[PlantDraw, ...]:
    """A campaign's ``[plant]``: each key a number or range (``[min, max]``, ``{min, max, log}``,
    ``{choice = [...]}``), or ``{ rel = <number or range> }``; ``parse_range(where, v)`` is the
    campaign's range parser.  Names and values are checked when the plan's scenarios are."""
    if table is None:
        return ()
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table of constants and effects, got {table!r}")
    out = []
    for name in sorted(table):
        v = table[name]
        if isinstance(v, dict) and "rel" in v:
            if set(v) != {"rel"}:
                raise ScenarioError(f"{where}.{name}: write {{ rel = r }} or {{ rel = [lo, hi] }} "
                                    "and no other key")
            out.append(PlantDraw(name, parse_range(f"{where}.{name}.rel", v["rel"]), True))
        else:
            out.append(PlantDraw(name, parse_range(f"{where}.{name}", v)))
    return tuple(out)


def draw_plant(draws: tuple[PlantDraw, ...], rng) -> dict:
    """One run's ``[plant]`` table (a scenario dict entry), one draw per key in name order."""
    table = {}
    for d in draws:
        x = d.quantity.draw(rng)
        x = int(x) if float(x).is_integer() and abs(x) < 2**53 else x
        table[d.name] = {"rel": x} if d.rel else x
    return table
