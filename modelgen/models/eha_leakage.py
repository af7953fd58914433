"""Internal leakage across the piston as a third process fault (An and Sepehri's EKF case).

Three declarations:

``eha_truth_leakage`` (truth)
    The paper's truth ``eha_truth`` with its cross-piston leakage coefficient scheduled like Ksd
    and beta (``C_leak``, nominal the truth's ``C2g``: at the nominal value it *is* ``eha_truth``),
    and with each chamber pressure measured besides the differential one (``p1``, ``p2``).
``eha_leakage`` (lumped estimator)
    The paper's ``eha`` with the flow-pressure term ``C2g Pm`` estimated as the random walk
    ``C_leak`` beside Ksd and beta, from the paper's sensors (x, Pm; i_c as input).  Leakage and
    compressibility enter the *same* pressure equation,

        (Vo / 4 beta k(x)) Pm' = Q(i_v, Pm) - A v - C_leak Pm,

    so structurally they are not separable from x, Pm and i_c (faultdiagnosistoolbox's structural
    analysis finds them in one equivalence class).  Numerically the leakage flow is in phase with
    Pm and the compressibility flow with Pm', a quarter period apart on a sinusoid, and from x and
    Pm together the two estimates are nearly uncorrelated (0.05 over a command period).  But the
    bank also needs them from x alone and from Pm alone, and at the paper's command those carry
    far too little information per 50 ms (CRLB of beta 58 % and 107 %); four times the command
    frequency, or the chamber pressures below, make it so (``docs_models.md`` has the numbers).
``eha_chambers`` (two-chamber estimator)
    Both chamber pressures as states and measurements.  The leakage flow leaves one chamber and
    enters the other, so it cancels in the volume-weighted sum ``V1 P1' + V2 P2' = beta (q1 - q2)``
    while compressibility does not: with p1 and p2 measured, beta is seen in the common mode and
    the leakage in the difference, and the three parameters separate.
"""

from __future__ import annotations

import dataclasses

import casadi as ca

from ..params import EHA_CONSTANTS, SENSOR_NOISE_STD, SENSOR_RANGE
from ..spec import (AugmentedParameter, Constant, Estimator, Measurement, ModelSpec, Quantity,
                    Symbols)
from ..truth import Sensor
from .eha import (INPUTS, MEASUREMENTS, ORIFICE_FLOOR, PARAMETERS, STATES, T_SAMPLE,
                  _valve_lag, chamber_stiffening, valve_flow)
from .eha_truth import V_MIN, eha_truth

C_LEAK_NOM = next(c.value for c in EHA_CONSTANTS if c.name == "C2g")
L_PER_MIN_PER_MPA = 6e4 * 1e6          # (m^3/s/Pa) -> L/min/MPa

LEAKAGE = AugmentedParameter(
    "C_leak", "m^3/s/Pa", C_LEAK_NOM, "internal (cross-piston) leakage coefficient",
    "L/min/MPa", L_PER_MIN_PER_MPA, nominal="C_leak_nom", bounds=(0.02, 50.0),
    fault="leakage", flag="LK")
LEAK_CONSTANT = Constant("C_leak_nom", C_LEAK_NOM, "m^3/s/Pa",
                         "nominal cross-piston leakage: the paper model's flow-pressure "
                         "coefficient C2g, all of it leakage in the truth (1.2 L/min/MPa)",
                         "L/min/MPa", L_PER_MIN_PER_MPA)
# C2g is what C_leak replaces: the lumped models carry no other flow-pressure term
CONSTANTS = tuple(c for c in EHA_CONSTANTS if c.name != "C2g") + (LEAK_CONSTANT,)

PRESSURE_SENSORS = (
    Measurement("p1", "Pa", 1e6, "chamber 1 pressure transducer", "MPa", 1e-6,
                sensor="pressure_1", noise_std=SENSOR_NOISE_STD["pm"],
                range=SENSOR_RANGE["p_chamber"]),
    Measurement("p2", "Pa", 1e6, "chamber 2 pressure transducer", "MPa", 1e-6,
                sensor="pressure_2", noise_std=SENSOR_NOISE_STD["pm"],
                range=SENSOR_RANGE["p_chamber"]),
)


# -- the truth -------------------------------------------------------------------------------------

def eha_truth_leakage():
    """``eha_truth`` with the leakage scheduled and each chamber pressure measured."""
    base = eha_truth()

    def plant(s):
        return base.plant(Symbols(dict(vars(s), C2g=s.C_leak)))

    def sensors(s):
        return dict(base.sensors_fn(s), p1=s.P1, p2=s.P2)

    return dataclasses.replace(
        base, name="eha_truth_leakage",
        description=base.description + "; cross-piston leakage scheduled (C_leak); chamber "
                    "pressures p1, p2 measured",
        scheduled=base.scheduled + (Quantity("C_leak", "m^3/s/Pa",
                                             description="cross-piston leakage coefficient"),),
        constants=base.constants + (LEAK_CONSTANT,),
        plant=plant,
        # chamber transducers 0 .. 250 bar absolute, above the 210 bar supply
        sensors=base.sensors + tuple(Sensor(m.name, m.sensor, m.unit, m.noise_std, m.description,
                                            (0.0, 25.0e6))
                                     for m in PRESSURE_SENSORS),
        sensors_fn=sensors)


# -- the lumped estimator --------------------------------------------------------------------------

def _lumped_dynamics(s):
    return {
        "x": s.v,
        "v": (-s.Ksd / s.lT**2 * s.x - s.beq * s.v + s.A * s.Pm) / s.m,
        "Pm": 4 * s.beta / s.Vo * chamber_stiffening(s)
        * (valve_flow(s, s.i_v, True) - s.A * s.v - s.C_leak * s.Pm),
    }


def eha_leakage() -> ModelSpec:
    """``eha`` (lumped pressure) with the cross-piston leakage ``C_leak`` as a third random
    walk."""
    return ModelSpec(
        name="eha_leakage",
        description="EHA, 3rd order + Ksd, beta, C_leak random walks (lumped pressure), servo "
                    "valve lag on i_c, square-root orifice flow, two-chamber stiffness",
        states=STATES,
        parameters=PARAMETERS + (LEAKAGE,),
        inputs=INPUTS,
        input_states=(Quantity("i_v", "A", 1e-3, "spool position as equivalent current "
                               "(valve lag)", "mA", 1e3),),
        input_dynamics=_valve_lag,
        measurements=MEASUREMENTS,
        constants=CONSTANTS,
        dynamics=_lumped_dynamics,
        measure=lambda s: {"x": s.x, "pm": s.Pm},
        bank=(Estimator("E1", ("x", "pm")), Estimator("E2", ("x",)), Estimator("E3", ("pm",))),
        T=T_SAMPLE,
        truth="eha_truth_leakage",
    )


# -- the two-chamber estimator ---------------------------------------------------------------------

def _chamber_dynamics(s):
    V1 = ca.fmax(s.Vo / 2 + s.A * s.x, V_MIN)
    V2 = ca.fmax(s.Vo / 2 - s.A * s.x, V_MIN)
    k = s.C1g * s.i_v * ca.sqrt(2 / s.Ps)
    opening = s.i_v >= 0
    floor = ORIFICE_FLOOR * s.Ps        # the square root's slope stays finite at an empty chamber

    def root(dp):
        return ca.sqrt(ca.fmax(dp, floor))

    q1 = k * ca.if_else(opening, root(s.Ps - s.P1), root(s.P1))
    q2 = k * ca.if_else(opening, root(s.P2), root(s.Ps - s.P2))
    leak = s.C_leak * (s.P1 - s.P2)
    return {
        "x": s.v,
        "v": (s.A * (s.P1 - s.P2) - s.Ksd / s.lT**2 * s.x - s.beq * s.v) / s.m,
        "P1": s.beta / V1 * (q1 - s.A * s.v - leak),
        "P2": s.beta / V2 * (-q2 + s.A * s.v + leak),
    }


def eha_chambers() -> ModelSpec:
    """Both chamber pressures as states and measurements (p1, p2), with Ksd, beta and ``C_leak``
    estimated."""
    return ModelSpec(
        name="eha_chambers",
        description="EHA, two chambers (x, v, P1, P2) + Ksd, beta, C_leak random walks, servo "
                    "valve lag on i_c, per-chamber square-root orifices; p1, p2 measured",
        states=(STATES[0], STATES[1],
                Quantity("P1", "Pa", 1e6, "chamber 1 pressure", "MPa", 1e-6),
                Quantity("P2", "Pa", 1e6, "chamber 2 pressure", "MPa", 1e-6)),
        parameters=PARAMETERS + (LEAKAGE,),
        inputs=INPUTS,
        input_states=(Quantity("i_v", "A", 1e-3, "spool position as equivalent current "
                               "(valve lag)", "mA", 1e3),),
        input_dynamics=_valve_lag,
        measurements=(MEASUREMENTS[0],) + PRESSURE_SENSORS,
        constants=CONSTANTS,
        dynamics=_chamber_dynamics,
        measure=lambda s: {"x": s.x, "p1": s.P1, "p2": s.P2},
        bank=(Estimator("E1", ("x", "p1")), Estimator("E2", ("x", "p2")),
              Estimator("E3", ("p1", "p2"))),
        T=T_SAMPLE,
        truth="eha_truth_leakage",
    )
