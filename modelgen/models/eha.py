"""The paper's EHA estimator models: 3rd-order actuator augmented with Ksd and beta.

Two variants share one builder:

``eha`` (default)
    The paper's eq. 2.2 with three declared corrections that the physical actuator (and the
    truth model) needs: the measured coil current passes through the servo valve's first-order
    lag (known input dynamics, state ``i_v``); the valve flow carries the orifice factor
    ``sqrt(1 - sign(i_v) Pm / Ps)``; and the oil-column stiffness carries the two-chamber factor
    :func:`chamber_stiffening`.  Without the lag the beta estimate is dragged to about 0.3x
    nominal; without the orifice term Ksd is misread by up to 2x and beta can go negative;
    without the chamber factor beta reads a few percent high.  For calibration on a real
    actuator it also carries Coulomb friction ``Fc v / sqrt(v^2 + v_coulomb^2)`` (nominal ``Fc = 0``, so
    the datasheet model is unchanged) and treats ``wv`` as the valve's *effective* first-order
    bandwidth; the constants ``ehafdd calibrate`` may fit are declared with ``calibrate`` bounds
    (``modelgen.params.CALIBRATION_BOUNDS``).
``eha_valve2``
    ``eha`` with the servo valve as the second-order system a datasheet gives (known input
    dynamics, states ``i_v`` and ``i_v_dot``): ``i_v'' = wn^2 (i_c - i_v) - 2 zeta wn i_v'``
    with ``wn = valve_wn``, ``zeta = valve_zeta`` instead of the effective lag ``wv``.  The
    first-order lag matches a second-order valve's group delay ``2 zeta / wn`` at the command's
    frequencies but not its transient: on a plant with a second-order valve the calibrated
    ``eha`` bank isolates a flex-seal step 2.2x later than on the nominal plant (its beta
    estimates swing past threshold after the step); this model is the one to calibrate on a real
    actuator (docs/calibration.md).
``eha_linear``
    The paper's purely linear model exactly (eq. 2.1-2.3, input ``i_c`` straight into the flow),
    kept so that its limits can be shown.
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from ..params import (CALIBRATION_BOUNDS, EHA_CONSTANTS, ESTIMATOR_EXTRA_CONSTANTS, KGF_PER_CM2,
                      KGFM_PER_DEG, SENSOR_NOISE_STD, SENSOR_RANGE, VALVE2_CONSTANTS)
from ..spec import AugmentedParameter, Constant, Estimator, Measurement, ModelSpec, Quantity

T_SAMPLE = 10e-6   # s, the paper's sample period

STATES = (
    Quantity("x", "m", 1e-3, "piston position", "mm", 1e3),
    Quantity("v", "m/s", 0.1, "piston velocity"),
    Quantity("Pm", "Pa", 1e6, "differential (load) pressure", "MPa", 1e-6),
)
PARAMETERS = (
    AugmentedParameter("Ksd", "N*m/rad", 800.0 * KGFM_PER_DEG, "flex-seal stiffness",
                       "kgf*m/deg", 1.0 / KGFM_PER_DEG, nominal="Ksd_nom", bounds=(0.05, 20.0),
                       fault="flex_seal", flag="FS"),
    AugmentedParameter("beta", "Pa", 7000.0 * KGF_PER_CM2, "bulk modulus of the oil",
                       "kgf/cm^2", 1.0 / KGF_PER_CM2, nominal="beta_nom", bounds=(0.02, 5.0),
                       fault="bulk_modulus", flag="BM"),
)
INPUTS = (Measurement("i_c", "A", 1e-3, "servo valve coil current (measured)", "mA", 1e3,
                      sensor="current", noise_std=SENSOR_NOISE_STD["i_c"],
                      range=SENSOR_RANGE["i_c"]),)
MEASUREMENTS = (
    Measurement("x", "m", 1e-3, "LVDT position", "mm", 1e3, sensor="lvdt",
                noise_std=SENSOR_NOISE_STD["x"], range=SENSOR_RANGE["x"]),
    Measurement("pm", "Pa", 1e6, "differential pressure transducer", "MPa", 1e-6,
                sensor="pressure", noise_std=SENSOR_NOISE_STD["pm"], range=SENSOR_RANGE["pm"]),
)
BANK = (
    Estimator("E1", ("x", "pm")),
    Estimator("E2", ("x",)),
    Estimator("E3", ("pm",)),
)

def calibratable_constants(constants: tuple[Constant, ...],
                           bounds: dict[str, tuple[float, float]] = CALIBRATION_BOUNDS
                           ) -> tuple[Constant, ...]:
    """``constants`` with ``calibrate`` set from ``bounds`` (names not in ``bounds`` are held)."""
    return tuple(dataclasses.replace(c, calibrate=bounds[c.name]) if c.name in bounds else c
                 for c in constants)


CONSTANTS = calibratable_constants(EHA_CONSTANTS + ESTIMATOR_EXTRA_CONSTANTS)
# the second-order valve's model: its natural frequency and damping replace the effective lag wv
VALVE2_MODEL_CONSTANTS = calibratable_constants(
    tuple(c for c in EHA_CONSTANTS if c.name != "wv") + VALVE2_CONSTANTS
    + ESTIMATOR_EXTRA_CONSTANTS)

ORIFICE_FLOOR = 1e-6   # keeps the square root real when |Pm| reaches Ps (valve fully loaded)


def valve_flow(s, current, orifice: bool):
    """Load flow through the servo valve for a spool position given as equivalent current.

    ``Q = C1g * i * sqrt(1 - sign(i) Pm / Ps)`` (critical-centre valve, square-root law), or the
    linear ``C1g * i`` of the paper's model when ``orifice`` is false.
    """
    if not orifice:
        return s.C1g * current
    return s.C1g * current * ca.sqrt(ca.fmax(1 - ca.sign(current) * s.Pm / s.Ps, ORIFICE_FLOOR))


def chamber_stiffening(s):
    """``(Vo / 4) (1 / V1 + 1 / V2)`` with ``V1,2 = Vo / 2 +- A x``: 1 at mid-stroke.

    The oil-column stiffness of two chambers grows as the piston leaves the centre; the paper's
    lumped ``4 beta / Vo`` is its value at ``x = 0``.  Ignoring it biases beta by the mean of
    ``1 / (1 - (2 A x / Vo)^2)`` over the stroke used (about +3 % for the paper's command).
    """
    eps = 2 * s.A * s.x / s.Vo
    # floored: an estimate of x pushed past the stroke by a sensor fault must not make it blow up
    return 1 / ca.fmax(1 - eps**2, 0.05)


def coulomb(s):
    """Coulomb friction force ``Fc v / sqrt(v^2 + v_coulomb^2)`` (algebraic smoothed sign, as
    the truth's; 0 at the nominal Fc = 0)."""
    return s.Fc * s.v / ca.sqrt(s.v**2 + s.v_coulomb**2)


def _dynamics(orifice: bool, valve_lag: bool):
    def dynamics(s):
        current = s.i_v if valve_lag else s.i_c
        stiff = chamber_stiffening(s) if orifice else 1
        return {
            "x": s.v,
            "v": (-s.Ksd / s.lT**2 * s.x - s.beq * s.v - (coulomb(s) if orifice else 0)
                  + s.A * s.Pm) / s.m,
            "Pm": 4 * s.beta / s.Vo * stiff
            * (valve_flow(s, current, orifice) - s.A * s.v - s.C2g * s.Pm),
        }
    return dynamics


def _measure(s):
    return {"x": s.x, "pm": s.Pm}


def _valve_lag(s):
    return {"i_v": s.wv * (s.i_c - s.i_v)}


def _valve_second_order(s):
    """``i_v'' = wn^2 (i_c - i_v) - 2 zeta wn i_v'`` as two first-order input states (the
    truth's second-order valve, with the model's constants ``valve_wn`` and ``valve_zeta``)."""
    return {"i_v": s.i_v_dot,
            "i_v_dot": (s.valve_wn**2 * (s.i_c - s.i_v)
                        - 2 * s.valve_zeta * s.valve_wn * s.i_v_dot)}


# The valve's input states.  The spool rate is scaled by 1 A/s (1 mA/ms): a 2 mA swing through
# a valve pole near 600 rad/s moves at ~1.2 A/s, so both input states are O(1) in the
# calibration's node states (scaled by 1 mA like i_v, the rate would be ~1e3).  Named apart from
# the truth's ``i_v_rate`` on purpose: the analyses (observability, robustness) take an input
# state named like a truth state from the truth's trajectory, and the nominal truth's valve is
# the first-order lag, whose ``i_v_rate`` is 0 -- that would zero every sensitivity to
# ``valve_zeta``; ``i_v_dot`` is propagated by the model's own valve from the truth's ``i_v``.
VALVE_STATES = {
    "lag": (Quantity("i_v", "A", 1e-3, "spool position as equivalent current (valve lag)",
                     "mA", 1e3),),
    "second_order": (Quantity("i_v", "A", 1e-3, "spool position as equivalent current "
                              "(second-order valve)", "mA", 1e3),
                     Quantity("i_v_dot", "A/s", 1.0, "spool velocity as equivalent current rate "
                              "(second-order valve)", "mA/ms", 1.0)),
    "none": (),
}
VALVE_DYNAMICS = {"lag": _valve_lag, "second_order": _valve_second_order, "none": None}


def make_eha(name: str = "eha", *, orifice: bool = True, valve_lag: bool = True,
             valve: str | None = None) -> ModelSpec:
    """Build an EHA estimator spec; see the module docstring for the variants.

    ``valve`` is ``"lag"`` (first-order, constant ``wv``), ``"second_order"`` (constants
    ``valve_wn``, ``valve_zeta``) or ``"none"`` (``i_c`` straight into the flow); absent, it
    follows ``valve_lag``.
    """
    valve = valve or ("lag" if valve_lag else "none")
    if valve not in VALVE_STATES:
        raise ValueError(f"make_eha: valve expected one of {', '.join(VALVE_STATES)}; "
                         f"got {valve!r}")
    return dataclasses.replace(ModelSpec(
        name=name,
        description=("EHA, 3rd order + Ksd, beta random walks"
                     + {"lag": ", servo valve lag on i_c",
                        "second_order": ", second-order servo valve on i_c", "none": ""}[valve]
                     + (", square-root orifice flow, two-chamber stiffness" if orifice
                        else ", linear valve flow")),
        states=STATES,
        parameters=PARAMETERS,
        inputs=INPUTS,
        input_states=VALVE_STATES[valve],
        input_dynamics=VALVE_DYNAMICS[valve],
        measurements=MEASUREMENTS,
        constants=VALVE2_MODEL_CONSTANTS if valve == "second_order" else CONSTANTS,
        dynamics=_dynamics(orifice, valve != "none"),
        measure=_measure,
        bank=BANK,
        T=T_SAMPLE,
        truth="eha_truth",
    ), tuning=family_tuning(name, valve, orifice))


# the shipped model whose declared tuning a variant of make_eha runs with, by (valve, orifice)
TUNING_FAMILY = {("lag", True): "eha", ("lag", False): "eha", ("second_order", True): "eha_valve2",
                 ("second_order", False): "eha_valve2", ("none", False): "eha_linear",
                 ("none", True): "eha_linear"}


def family_tuning(name: str, valve: str, orifice: bool) -> dict:
    """The tuning a model built by :func:`make_eha` carries: its own declared tuning file when
    ``name`` is a shipped model's, else the tuning of the shipped model of its family (so a model
    derived from a shipped one, renamed, keeps the tuning it was derived from)."""
    from .tuning import declared_tuning
    own = declared_tuning(name)
    if own:
        return own
    parent = declared_tuning(TUNING_FAMILY[(valve, orifice)])
    return {k: v for k, v in parent.items() if k != "model"}   # it is this model's now


def eha() -> ModelSpec:
    """The paper's model: first-order valve lag, square-root orifices; Ksd and beta estimated by E1
    (x, pm), E2 (x), E3 (pm)."""
    return make_eha("eha")


def eha_valve2() -> ModelSpec:
    """``eha`` with the servo valve second order (constants ``valve_wn``, ``valve_zeta``): the
    model to calibrate."""
    return make_eha("eha_valve2", valve="second_order")


def eha_linear() -> ModelSpec:
    """The paper's purely linear model (eq. 2.1-2.3: no orifice factor, no valve lag), kept to show
    its limits."""
    return make_eha("eha_linear", orifice=False, valve_lag=False)
