"""Model declaration: the frozen data that describes an estimator model and its EKF bank.

A model is data. :class:`ModelSpec` names the physical states, the augmented (random-walk)
parameters, the known inputs and their known input dynamics, the measurements with the sensor
that produces each, the constant parameters with values and units, the continuous-time dynamics
as builder functions returning CasADi SX expressions, the discretisation, and the bank (which
estimator uses which measurements).  Everything else -- the discrete model, the scaled Jacobians,
the EKF step, the diagnosis matrix, the observability analysis and the C code -- is derived from
the spec by functions elsewhere in :mod:`modelgen`; nothing here is mutated.

The builder functions receive a :class:`Symbols` namespace whose attributes are the *physical*
(SI, unscaled) symbols of every state, parameter, input, input state and constant, so a model is
written in the textbook's variables; the generator applies the declared scaling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from .errors import ModelSpecError, shown


@dataclass(frozen=True)
class Quantity:
    """A named, unit-carrying quantity of a model.

    Parameters
    ----------
    name : str
        Identifier (a valid Python and C identifier).
    unit : str
        SI unit of the physical value.
    scale : float
        The estimator works on ``value / scale`` so that every state is O(1).
    description : str
        One line for reports.
    display_unit, display_factor :
        Unit used in reports beside SI (the paper's units); ``display = SI * display_factor``.
    """

    name: str
    unit: str
    scale: float = 1.0
    description: str = ""
    display_unit: str | None = None
    display_factor: float = 1.0


@dataclass(frozen=True)
class AugmentedParameter(Quantity):
    """A physical parameter estimated as a random-walk state.

    ``nominal`` names the constant holding its nominal value; ``bounds`` is the physical range as
    multiples of the nominal value (the estimate is clipped to it); ``fault`` names the process
    fault that changes it and ``flag`` the short name of its detection flags (``FS``, ``BM``).

    ``healthy`` is the plausibility range of a healthy unit's value, as multiples of the
    nominal (default ``(0.5, 1.5)``): ``ehafdd calibrate --fit <nominal>`` fits the unit's
    healthy baseline inside it, and refuses a recording whose fit falls outside (the unit may
    already be faulty); ``--constants`` accepts a baseline only inside it.
    """

    nominal: str = ""
    bounds: tuple[float, float] = (0.0, math.inf)
    fault: str = ""
    flag: str = ""
    healthy: tuple[float, float] = (0.5, 1.5)


@dataclass(frozen=True)
class Measurement(Quantity):
    """A measured output and the sensor that produces it (``sensor`` is the fault target name).

    ``noise_std`` is the sensor's standard deviation per sample, in SI units; it is the default
    measurement-noise level of the bank configuration.

    ``range`` is the channel's declared plausible range ``(lo, hi)`` in SI, finite with
    ``lo < hi``: a reading outside it is impossible for the plant and its sensor (a monitor
    treats it as a missing sample).  ``None`` (the default) declares none, i.e. (-inf, inf).
    Declared on inputs too (an input given as a ``Measurement``).
    """

    sensor: str = ""
    noise_std: float = 0.0
    range: tuple[float, float] | None = None


@dataclass(frozen=True)
class Constant:
    """A constant model parameter: value in SI, unit, and a one-line justification.

    ``calibrate`` declares the constant *calibratable*: ``(lo, hi)``, the physical range in SI
    that ``ehafdd calibrate`` may move it in (``None``, the default: held at ``value``).  The
    nominals of augmented parameters never declare it: they are held unless ``--fit`` names
    them, and then fitted as the unit's healthy baseline inside the parameter's ``healthy``
    range, so a fault is not absorbed into them.
    """

    name: str
    value: float
    unit: str
    why: str
    display_unit: str | None = None
    display_factor: float = 1.0
    calibrate: tuple[float, float] | None = None


@dataclass(frozen=True)
class Estimator:
    """One member of the bank: its name and the measurements it uses."""

    name: str
    measurements: tuple[str, ...]


class UnknownSymbolError(ModelSpecError, AttributeError):
    """A model expression names a symbol the spec does not declare."""


class Symbols:
    """Attribute namespace of CasADi symbols handed to a model's builder functions."""

    def __init__(self, mapping: Mapping[str, object]):
        self.__dict__.update(mapping)

    def __getattr__(self, name: str):  # only called when the attribute is missing
        if name.startswith("__"):
            raise AttributeError(name)
        raise UnknownSymbolError(f"model expression uses unknown symbol {name!r}: declare it as "
                                 "a state, parameter, input, input state or constant")


Builder = Callable[[Symbols], Mapping[str, object]]


DISCRETISATIONS = ("euler", "rk4")


def parse_discretisation(text: str) -> tuple[str, int]:
    """``"euler"``, ``"rk4"``, ``"euler:N"`` or ``"rk4:N"`` -> ``(method, sub-steps per sample)``.

    Raises
    ------
    ValueError
        Any other text (the spec's validation names the field).

    Examples
    --------
    >>> parse_discretisation("rk4:3")
    ('rk4', 3)
    >>> parse_discretisation("euler")
    ('euler', 1)
    """
    method, _, n = str(text).partition(":")
    if method not in DISCRETISATIONS or (n and not (n.isdigit() and 1 <= int(n) <= 1000)):
        raise ValueError(f"expected one of {', '.join(DISCRETISATIONS)}, optionally with "
                         f"':N' sub-steps per sample (1 <= N <= 1000), e.g. 'rk4:2'; got {text!r}")
    return method, int(n) if n else 1


@dataclass(frozen=True)
class ModelSpec:
    """A parameter-augmented estimator model and its bank of EKFs.

    Parameters
    ----------
    name : str
        Model name; the prefix of every generated C symbol and the folder in ``generated/``.
    states : tuple of Quantity
        Physical states, in order.
    parameters : tuple of AugmentedParameter
        Random-walk parameters appended to the states (d/dt = 0 plus process noise).
    inputs : tuple of Quantity
        Known, measured inputs (for the EHA, the coil current ``i_c``).
    input_states : tuple of Quantity
        States of known input dynamics driven by the inputs (for the EHA, the servo valve's
        first-order lag).  They are propagated deterministically beside the filter, not estimated.
    measurements : tuple of Measurement
        Every measurement any estimator may use.
    constants : tuple of Constant
        Constant parameters; passed to the generated C as a vector argument (never baked in).
    dynamics : callable
        ``dynamics(s) -> {state: d state/dt}`` in physical units.
    measure : callable
        ``measure(s) -> {measurement: expression}`` in physical units.
    input_dynamics : callable or None
        ``input_dynamics(s) -> {input_state: d/dt}``.
    bank : tuple of Estimator
        The bank; each estimator's measurement subset.
    T : float
        Sample period in s.
    discretisation : str
        ``"euler"`` (forward Euler, the paper's eq. 2.3), ``"rk4"``, or either with ``":N"``
        sub-steps of ``T / N`` per sample (:func:`parse_discretisation`;
        a bank generated for another period chooses one, ``modelgen.variant.with_period``).
    truth : str or None
        Name of the truth model that fault studies of this bank simulate.
    tuning : mapping
        The bank's default tuning, declared beside the model: the same structure as a bank
        configuration file (``filter.q_rate``, ``filter.p0_std``, ``filter.r_std``, per-estimator
        tables, ``residuals``).  Written into the manifest (``default_config``), where the runtime
        validates it with the one parser of bank configurations; empty means the parser's defaults.
    """

    name: str
    description: str
    states: tuple[Quantity, ...]
    parameters: tuple[AugmentedParameter, ...]
    inputs: tuple[Quantity, ...]
    measurements: tuple[Measurement, ...]
    constants: tuple[Constant, ...]
    dynamics: Builder
    measure: Builder
    bank: tuple[Estimator, ...]
    T: float
    input_states: tuple[Quantity, ...] = ()
    input_dynamics: Builder | None = None
    discretisation: str = "euler"
    truth: str | None = None
    notes: tuple[str, ...] = field(default=())
    tuning: Mapping = field(default_factory=dict, compare=False)

    def __post_init__(self):
        validate(self)

    # -- derived names (cheap views, no stored state) -------------------------------------
    @property
    def estimator_states(self) -> tuple[Quantity, ...]:
        """States of every estimator: physical states followed by augmented parameters."""
        return self.states + self.parameters

    @property
    def n_x(self) -> int:
        """Number of estimator states: physical states plus augmented parameters."""
        return len(self.states) + len(self.parameters)

    def constant(self, name: str) -> Constant:
        """The constant ``name``.

        Raises
        ------
        ModelSpecError
            The model has no constant of that name.
        """
        for c in self.constants:
            if c.name == name:
                return c
        raise ModelSpecError(f"{self.name}: no constant named {name!r}")

    def constant_values(self) -> dict[str, float]:
        """Every constant's value by name (SI)."""
        return {c.name: c.value for c in self.constants}

    def baseline_bounds(self) -> dict[str, tuple[float, float]]:
        """The healthy range (SI) of each augmented parameter's nominal constant, by constant
        name: ``AugmentedParameter.healthy`` times the datasheet value."""
        out = {}
        for p in self.parameters:
            v = self.constant(p.nominal).value
            a, b = sorted((p.healthy[0] * v, p.healthy[1] * v))
            out[p.nominal] = (a, b)
        return out

    def calibratable(self) -> tuple[Constant, ...]:
        """Constants declared calibratable (``Constant.calibrate``), in declaration order."""
        return tuple(c for c in self.constants if c.calibrate is not None)

    def measurement(self, name: str) -> Measurement:
        """The measurement ``name``.

        Raises
        ------
        ModelSpecError
            The model has no measurement of that name.
        """
        for m in self.measurements:
            if m.name == name:
                return m
        raise ModelSpecError(f"{self.name}: no measurement named {name!r}")

    def sensors(self) -> tuple[str, ...]:
        """Sensor names in declaration order (fault targets of the sensor kind)."""
        return tuple(dict.fromkeys(m.sensor for m in self.measurements))


def _is_identifier(name: str) -> bool:
    return name.isidentifier() and name.isascii()


def _validate_range(where: str, rng) -> None:
    """A declared plausible range: None, or finite ``(lo, hi)`` with ``lo < hi``."""
    if rng is None:
        return
    try:
        lo, hi = (float(b) for b in rng)
    except (TypeError, ValueError):
        raise ModelSpecError(f"{where}: expected (lo, hi) in SI or None, got {rng!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ModelSpecError(f"{where}: expected finite lo < hi in SI (None: no range), got "
                             f"{shown(tuple(rng))}")


def validate(spec: ModelSpec) -> None:
    """Check a spec for consistency; raise :class:`ModelSpecError` naming the field and the fix."""
    if not _is_identifier(spec.name):
        raise ModelSpecError(f"model name: expected a C identifier, got {spec.name!r}")
    names: dict[str, str] = {}
    groups = (("states", spec.states), ("parameters", spec.parameters), ("inputs", spec.inputs),
              ("input_states", spec.input_states), ("measurements", spec.measurements),
              ("constants", spec.constants))
    for group, items in groups:
        for item in items:
            if not _is_identifier(item.name):
                raise ModelSpecError(f"{spec.name}.{group}: {item.name!r} is not an identifier")
            if group != "measurements":
                if item.name in names:
                    raise ModelSpecError(f"{spec.name}.{group}: {item.name!r} is already declared "
                                         f"in {names[item.name]}; names must be unique")
                names[item.name] = group
            if isinstance(item, Quantity) and not (item.scale > 0 and math.isfinite(item.scale)):
                raise ModelSpecError(f"{spec.name}.{group}.{item.name}.scale: expected a positive "
                                     f"finite number, got {shown(item.scale)}")
    for group, items in (("inputs", spec.inputs), ("measurements", spec.measurements)):
        for item in items:
            _validate_range(f"{spec.name}.{group}.{item.name}.range", getattr(item, "range", None))
    held = {p.nominal for p in spec.parameters}
    for c in spec.constants:
        if c.calibrate is None:
            continue
        where = f"{spec.name}.constants.{c.name}.calibrate"
        try:
            lo, hi = (float(b) for b in c.calibrate)
        except (TypeError, ValueError):
            raise ModelSpecError(f"{where}: expected (lo, hi) in SI, got {c.calibrate!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= c.value <= hi and lo < hi):
            raise ModelSpecError(f"{where}: expected finite lo <= value ({c.value!r}) <= hi with "
                                 f"lo < hi, got {c.calibrate!r}")
        if c.name in held:
            raise ModelSpecError(f"{where}: {c.name!r} is the nominal of an augmented parameter; "
                                 "it must stay at its datasheet value (a fault would be absorbed "
                                 "into it): remove calibrate")
    for p in spec.parameters:
        if p.nominal not in {c.name for c in spec.constants}:
            raise ModelSpecError(f"{spec.name}.parameters.{p.name}.nominal: {p.nominal!r} is not "
                                 "a declared constant")
        lo, hi = p.bounds
        if not (0 <= lo < 1 < hi):
            raise ModelSpecError(f"{spec.name}.parameters.{p.name}.bounds: expected lo < 1 < hi "
                                 f"(multiples of nominal), got {shown(p.bounds)}")
        try:
            h_lo, h_hi = (float(b) for b in p.healthy)
        except (TypeError, ValueError):
            raise ModelSpecError(f"{spec.name}.parameters.{p.name}.healthy: expected (lo, hi) as "
                                 f"multiples of the nominal, got {p.healthy!r}") from None
        if not (lo <= h_lo < 1 < h_hi <= hi and math.isfinite(h_hi)):
            raise ModelSpecError(f"{spec.name}.parameters.{p.name}.healthy: expected lo < 1 < hi "
                                 f"(multiples of nominal) inside bounds {shown(p.bounds)}, got "
                                 f"{shown(p.healthy)}")
        if not p.fault or not p.flag:
            raise ModelSpecError(f"{spec.name}.parameters.{p.name}: fault and flag names are required")
    if len({m.name for m in spec.measurements}) != len(spec.measurements):
        raise ModelSpecError(f"{spec.name}.measurements: duplicate measurement names")
    meas = {m.name for m in spec.measurements}
    if not spec.bank:
        raise ModelSpecError(f"{spec.name}.bank: declare at least one estimator")
    for e in spec.bank:
        if not e.measurements:
            raise ModelSpecError(f"{spec.name}.bank.{e.name}: an estimator needs a measurement")
        for m in e.measurements:
            if m not in meas:
                raise ModelSpecError(f"{spec.name}.bank.{e.name}: unknown measurement {m!r}; "
                                     f"expected one of {sorted(meas)}")
    if len({e.name for e in spec.bank}) != len(spec.bank):
        raise ModelSpecError(f"{spec.name}.bank: duplicate estimator names")
    if bool(spec.input_states) != (spec.input_dynamics is not None):
        raise ModelSpecError(f"{spec.name}: input_states and input_dynamics go together")
    try:
        parse_discretisation(spec.discretisation)
    except ValueError as exc:
        raise ModelSpecError(f"{spec.name}.discretisation: {exc}") from None
    if not (spec.T > 0 and math.isfinite(spec.T)):
        raise ModelSpecError(f"{spec.name}.T: expected a positive sample period, "
                             f"got {shown(spec.T)}")
