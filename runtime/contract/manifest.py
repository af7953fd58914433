"""The contract as a type: a generated model's ``manifest.json``, read once, with the facts the
runtime derives from it in one place.

:class:`Manifest` is what :func:`runtime.contract.loader.load_manifest` returns.  Its typed fields
(:attr:`Manifest.parameters`, :attr:`Manifest.inputs`, :attr:`Manifest.measurements`,
:attr:`Manifest.estimators`, :meth:`Manifest.samples`, :attr:`Manifest.tuning_model`) are the
facts the runtime used to re-derive where it needed them -- the augmented parameters by
``kind == "parameter"``, seconds turned into samples with ``T``, the model whose tuning a float
build takes.  It is also the JSON document itself, a read-only ``dict`` (``manifest["dmatrix"]``),
so every key the model side writes stays readable without a field for each.

A manifest of a truth model (``kind = "truth"``) has no estimators and no augmented parameters:
those fields are empty.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ehafdd.contract import samples


@dataclass(frozen=True)
class Parameter:
    """An augmented (random-walk) parameter of the bank's state.

    ``index`` is its position in the state vector, ``position`` among the parameters (the
    column of the flags); ``fault`` and ``flag`` the process fault it monitors and that fault's
    flag name; ``nominal`` and ``scale`` SI; ``bounds`` the plausibility range as multiples of the
    nominal (or None).
    """

    name: str
    index: int
    position: int
    fault: str | None
    flag: str | None
    nominal: float
    scale: float
    unit: str
    display_unit: str
    display_factor: float
    bounds: tuple[float, float] | None = None

    @property
    def flag_ref(self) -> float:
        """The parameter's scale relative to its nominal: a flag's band in scaled units is its
        relative threshold divided by this."""
        return self.scale / self.nominal


@dataclass(frozen=True)
class Channel:
    """An input or a measurement column: ``index`` in its group, the ``sensor`` that reads it,
    the declared white ``noise_std`` (SI, or None) and plausible ``range`` (SI, or None)."""

    name: str
    index: int
    kind: str
    sensor: str | None
    unit: str
    scale: float
    noise_std: float | None
    range: tuple[float, float] | None
    display_unit: str
    display_factor: float


@dataclass(frozen=True)
class EstimatorLayout:
    """One estimator of the bank: the measurements it uses (names and indices) and their sensors."""

    name: str
    measurements: tuple[str, ...]
    measurement_indices: tuple[int, ...]
    sensors: tuple[str, ...]


def _pair(v) -> tuple[float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]))


def _channel(d: dict, index: int, kind: str) -> Channel:
    return Channel(name=d["name"], index=index, kind=kind, sensor=d.get("sensor"),
                   unit=d.get("unit", ""), scale=float(d.get("scale", 1.0)),
                   noise_std=d.get("noise_std"), range=_pair(d.get("range")),
                   display_unit=d.get("display_unit", d.get("unit", "")),
                   display_factor=float(d.get("display_factor", 1.0)))


def _read_only(self, *args, **kwargs):
    """Refused: a Manifest is read-only."""
    raise TypeError("a Manifest is read-only (the loader shares it): change a copy, "
                    "manifest.to_dict()")


class Manifest(dict):
    """A generated model's manifest (see the module docstring): the JSON document as a read-only
    ``dict`` (so ``json.dumps`` and ``dict(manifest, key=value)`` work), with typed fields.

    Parameters
    ----------
    raw : dict
        The JSON document.
    folder : Path, optional
        The model folder it was read from.

    Attributes
    ----------
    model, kind : str
        The model's name; ``estimator_bank`` or ``truth``.
    T : float or None
        The sample period, s.
    parameters : tuple of Parameter
        The augmented parameters, in state order.
    inputs, measurements : tuple of Channel
        The bank's input and measurement columns.
    estimators : tuple of EstimatorLayout
        The bank's estimators.
    """

    def __init__(self, raw: Mapping, folder: Path | None = None):
        super().__init__(raw)
        r = self
        self.folder = None if folder is None else Path(folder)
        self.model = r.get("model", "")
        self.kind = r.get("kind", "")
        self.T = r.get("T")
        params = []
        if r.get("kind") == "estimator_bank":
            for i, s in enumerate(r.get("states", [])):
                if s.get("kind") != "parameter":
                    continue
                params.append(Parameter(
                    name=s["name"], index=i, position=len(params), fault=s.get("fault"),
                    flag=s.get("flag"), nominal=float(s["nominal"]), scale=float(s["scale"]),
                    unit=s.get("unit", ""), display_unit=s.get("display_unit", s.get("unit", "")),
                    display_factor=float(s.get("display_factor", 1.0)),
                    bounds=_pair(s.get("bounds"))))
        self.parameters = tuple(params)
        bank = r.get("kind") == "estimator_bank"
        self.inputs = tuple(_channel(d, i, "input") for i, d in enumerate(r.get("inputs", []))
                            ) if bank else ()
        self.measurements = tuple(_channel(d, i, "measurement")
                                  for i, d in enumerate(r.get("measurements", []))) if bank else ()
        self.estimators = tuple(
            EstimatorLayout(e["name"], tuple(e["measurements"]),
                            tuple(e["measurement_indices"]), tuple(e.get("sensors", ())))
            for e in r.get("bank", [])) if bank else ()

    @classmethod
    def read(cls, path: str | Path) -> "Manifest":
        """The manifest in the JSON file ``path`` (no checks: see ``load_manifest``)."""
        path = Path(path)
        return cls(json.loads(path.read_text()), path.parent)

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = _read_only
    __ior__ = _read_only
    __hash__ = object.__hash__

    def __eq__(self, other):
        return dict.__eq__(self, other)

    def __reduce__(self):
        return (Manifest, (dict(self), self.folder))

    def __repr__(self) -> str:
        return f"Manifest({self.kind} {self.model!r}, T={self.T!r}, {self.folder})"

    def to_dict(self) -> dict:
        """A deep copy of the JSON document, to change or write."""
        return json.loads(json.dumps(self))

    # --- the derived facts ------------------------------------------------------------------
    @property
    def parameter_names(self) -> list[str]:
        """The augmented parameters' names, in state order."""
        return [p.name for p in self.parameters]

    @property
    def parameter_indices(self) -> list[int]:
        """The augmented parameters' positions in the state vector."""
        return [p.index for p in self.parameters]

    @property
    def estimator_names(self) -> list[str]:
        """The bank's estimators, in order."""
        return [e.name for e in self.estimators]

    @property
    def tuning_model(self) -> str:
        """The model whose tuning this bank runs with: itself, or for a variant (a float build, a
        calibrated copy) the model it is a variant of."""
        return self.get("variant_of") or self.model

    def parameter_of_fault(self) -> dict[str, str]:
        """``{process fault: the parameter that monitors it}``."""
        return {p.fault: p.name for p in self.parameters if p.fault is not None}

    def samples(self, seconds: float, minimum: int = 0) -> int:
        """``seconds`` as a number of samples at the model's period: ``round(seconds / T)``, at
        least ``minimum``.  The one conversion the runtime and the export share."""
        if self.T is None:
            raise ValueError(f"manifest of {self.model!r} declares no sample period T")
        return samples(seconds, self.T, minimum)


def as_manifest(manifest: Mapping) -> Manifest:
    """``manifest`` as a :class:`Manifest` (a plain dict -- a test's changed copy, say -- is
    wrapped; a Manifest comes back as it is)."""
    return manifest if isinstance(manifest, Manifest) else Manifest(manifest)
