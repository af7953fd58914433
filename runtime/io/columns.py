"""Column maps: which column of a test stand's CSV is which signal of the bank, in which unit.

A recording names its columns as its acquisition does (``lvdt_mm``, ``dp_bar``, ``coil_mA``) and
writes engineering units; the bank wants its own signal names (the manifest's inputs and
measurements, and ``t``) in SI.  A column map says, per signal, the column and its unit:

* a TOML file (``--columns map.toml``)::

      t = { column = "time_ms", unit = "ms" }
      x = { column = "lvdt_mm", unit = "mm" }
      pm = { column = "dp_bar", unit = "bar" }
      i_c = { column = "coil_mA", unit = "mA" }

* or on the command line, repeatable and overriding the file per signal
  (``--column x=lvdt_mm:mm``, ``--column pm=:bar`` keeps the column name ``pm``).

A signal not mapped is read from the column of its own name in SI.  Units are linear (a scale
factor to SI); a unit whose SI unit is not the signal's (``bar`` for a position) is refused
naming the column and the units that fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import RecordingError
from .tomlio import read_toml

KGF = 9.80665                      # N per kgf (standard gravity)
PSI = 6894.757293168361            # Pa per lbf/in^2 (0.45359237 kgf / 0.0254^2 m^2)

# unit -> (SI unit, factor to SI).  Spellings a test stand writes: um and µm, kgf/cm^2 and
# kgf/cm2, deg and °.
UNITS: dict[str, tuple[str, float]] = {
    "s": ("s", 1.0), "ms": ("s", 1e-3), "us": ("s", 1e-6), "µs": ("s", 1e-6),
    "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3), "um": ("m", 1e-6), "µm": ("m", 1e-6),
    "in": ("m", 0.0254),
    "Pa": ("Pa", 1.0), "kPa": ("Pa", 1e3), "MPa": ("Pa", 1e6), "bar": ("Pa", 1e5),
    "mbar": ("Pa", 1e2), "psi": ("Pa", PSI), "kgf/cm^2": ("Pa", KGF * 1e4),
    "kgf/cm2": ("Pa", KGF * 1e4),
    "A": ("A", 1.0), "mA": ("A", 1e-3), "uA": ("A", 1e-6), "µA": ("A", 1e-6),
    "rad": ("rad", 1.0), "mrad": ("rad", 1e-3), "deg": ("rad", math.pi / 180),
    "°": ("rad", math.pi / 180),
    "m/s": ("m/s", 1.0), "mm/s": ("m/s", 1e-3),
    "N": ("N", 1.0), "kN": ("N", 1e3), "kgf": ("N", KGF),
    "V": ("V", 1.0), "mV": ("V", 1e-3),
}


def units_for(si: str) -> list[str]:
    """The units whose SI unit is ``si`` (for messages)."""
    return [u for u, (s, _) in UNITS.items() if s == si]


@dataclass(frozen=True)
class ColumnSpec:
    """Where one signal is in the file: the column name and the unit its values are in."""

    signal: str
    column: str
    unit: str           # as written ("" for the signal's SI unit)
    factor: float       # SI value = factor * recorded value

    def as_json(self) -> dict:
        """The column, its unit and the SI factor, as written to ``result.json``."""
        return {"column": self.column, "unit": self.unit, "factor": self.factor}


def _entry(where: str, signal: str, v) -> dict:
    if isinstance(v, str):             # x = "lvdt_mm": the column, in SI
        return {"column": v}
    if not isinstance(v, dict):
        raise RecordingError(f"{where}: expected {{ column = \"...\", unit = \"...\" }}, got {v!r}")
    for k in v:
        if k not in ("column", "unit"):
            raise RecordingError(f"{where}: unknown key {k!r}; expected column, unit")
    for k in ("column", "unit"):
        if k in v and (not isinstance(v[k], str) or not v[k].strip()):
            raise RecordingError(f"{where}.{k}: expected a non-empty string, got {v[k]!r}")
    return dict(v)


def parse_column_map(data: dict, source: str = "<dict>") -> dict[str, dict]:
    """Validate the shape of a column map (signal -> {column, unit}); names are checked by
    :func:`resolve_columns` against the bank."""
    if not isinstance(data, dict):
        raise RecordingError(f"{source}: expected a table of signal = {{ column, unit }}")
    return {sig: _entry(f"{source}: {sig}", sig, v) for sig, v in data.items()}


def load_column_map(path: str | Path) -> dict[str, dict]:
    """Read and validate a column map TOML file (:func:`parse_column_map`).

    Raises
    ------
    RecordingError
        The file is missing, unreadable, not TOML or not a valid column map.
    """
    return parse_column_map(read_toml(path, RecordingError), str(path))


def parse_column_option(text: str) -> tuple[str, dict]:
    """``SIGNAL=COLUMN[:UNIT]`` (``x=lvdt_mm:mm``; ``pm=:bar`` keeps the column ``pm``)."""
    where = f"--column {text!r}"
    if "=" not in text:
        raise RecordingError(f"{where}: expected SIGNAL=COLUMN[:UNIT], e.g. x=lvdt_mm:mm")
    signal, rest = (s.strip() for s in text.split("=", 1))
    column, _, unit = rest.rpartition(":") if ":" in rest else (rest, "", "")
    column, unit = column.strip(), unit.strip()
    if not signal:
        raise RecordingError(f"{where}: no signal name before '='; expected e.g. x=lvdt_mm:mm")
    if ":" in rest and not unit:
        raise RecordingError(f"{where}: no unit after ':'; expected e.g. x=lvdt_mm:mm")
    entry = {}
    if column:
        entry["column"] = column
    if unit:
        entry["unit"] = unit
    if not entry:
        raise RecordingError(f"{where}: give a column, a unit or both (x=lvdt_mm:mm)")
    return signal, entry


def resolve_columns(mapping: dict[str, dict], signals: dict[str, str],
                    source: str = "column map") -> dict[str, ColumnSpec]:
    """Per signal (``signals``: name -> SI unit, including ``t`` in s) its column and factor.

    Raises
    ------
    RecordingError
        A mapped signal the bank does not have, a unit not in :data:`UNITS`, a unit that does
        not fit the signal's SI unit, or two signals read from one column.
    """
    for sig in mapping:
        if sig not in signals:
            raise RecordingError(f"{source}: {sig!r} is not a signal of this bank; map "
                                 f"{', '.join(signals)}")
    out = {}
    for sig, si in signals.items():
        m = mapping.get(sig, {})
        column = m.get("column", sig)
        unit = m.get("unit", "")
        if not unit:
            factor = 1.0
        elif unit not in UNITS:
            raise RecordingError(f"{source}: {sig} (column {column!r}): unknown unit {unit!r}; "
                                 f"for {si} use one of {', '.join(units_for(si)) or si}")
        else:
            u_si, factor = UNITS[unit]
            if u_si != si:
                raise RecordingError(
                    f"{source}: {sig} (column {column!r}): unit {unit!r} is in {u_si}, but {sig} "
                    f"is in {si}; use one of {', '.join(units_for(si)) or si}")
        out[sig] = ColumnSpec(sig, column, unit, factor)
    seen: dict[str, str] = {}
    for sig, c in out.items():
        if c.column in seen:
            raise RecordingError(f"{source}: {seen[c.column]} and {sig} are both read from column "
                                 f"{c.column!r}; map one of them to another column")
        seen[c.column] = sig
    return out


def column_map_from_options(path: str | None, options: list[str] | None) -> dict | None:
    """The column map of the command line: ``--columns FILE`` and then each ``--column``
    (which replaces the file's entry for its signal).  None when neither is given."""
    if path is None and not options:
        return None
    cmap = load_column_map(path) if path is not None else {}
    for text in options or ():
        signal, entry = parse_column_option(text)
        cmap[signal] = entry
    return cmap
