"""The EHA truth model: the full-order closed loop the estimators are tested against.

Independent of the estimator model: two chambers with position-dependent volumes, a critical-centre
servo valve with square-root orifice flow from the supply to each chamber (first-order spool lag),
internal leakage, the piston/nozzle with flex-seal stiffness, inertia, friction and end stops, and a
digital PI controller on the LVDT reading driving a current amplifier that saturates at the rated
current (conditional-integration anti-windup).  RK4 at the sample period.  At mid-stroke with
P1 + P2 = Ps it reduces to the estimator model's lumped equations, which is what makes the bank's
job possible -- and the remaining differences (volumes, per-chamber orifices, saturation, stops)
are what it must be robust to.

Unmodelled effects a real actuator shows, set per run (``[plant]`` of a scenario; absent = off):

* a second-order servo valve ``i_v'' = wn^2 (i_c - i_v) - 2 zeta wn i_v'`` with
  ``wn = 2 pi valve_hz`` and ``zeta = valve_damping`` (``valve_hz = 0``: the first-order lag
  ``i_v' = wv (i_c - i_v)`` of the model; the state ``i_v_rate`` then stays 0);
* Coulomb friction ``coulomb_N * v / sqrt(v^2 + v_coulomb^2)`` (a smoothed sign) opposing the
  piston velocity;
* ADC quantisation of the LVDT, pressure and current readings over their declared ranges.
"""

from __future__ import annotations

import math

import casadi as ca

from ..params import SENSOR_NOISE_STD, TRUTH_CONSTANTS
from ..spec import Constant, Quantity
from ..truth import Effect, Sensor, TruthSpec
from .eha import T_SAMPLE

V_MIN = 1e-6   # m^3, floor of a chamber volume (the end stops keep the piston well away from it)

COULOMB_SMOOTHING = Constant(
    "v_coulomb", 5e-4, "m/s",
    "velocity scale of the smoothed Coulomb sign v / sqrt(v^2 + v_coulomb^2): within 1 % of +-1 "
    "above 7 v_coulomb = 3.5 mm/s, under 3 % of the 0.13 m/s peak piston velocity of the paper's "
    "command; its slope coulomb_N / v_coulomb / m times T stays below 0.43 up to 20 kN, inside "
    "RK4's stability at T = 10 us (a square root, not tanh: the truth loop stays cheaper than the "
    "bank)")

# The maxima keep every effect resolved by RK4 at T = 10 us: a 2 kHz valve has wn T = 0.13 (and
# 2 zeta wn T = 1.3 at zeta = 5, inside RK4's real stability limit 2.78); 20 kN of Coulomb force
# (a fifth of the 94 kN stall force A Ps) has the slope (20e3 / v_coulomb) / m T = 0.43.
EFFECTS = (
    Effect("valve_hz", "Hz", 0.0, "positive",
           "natural frequency of a second-order servo valve (absent: the first-order lag wv)",
           maximum=2000.0),
    Effect("valve_damping", "1", 0.7, "positive",
           "damping ratio of the second-order servo valve (default 0.7, a datasheet-typical value)",
           requires="valve_hz", maximum=5.0),
    Effect("coulomb_N", "N", 0.0, "nonneg",
           "Coulomb friction force of the seals, smoothed sign v / sqrt(v^2 + v_coulomb^2)",
           maximum=20.0e3),
)


def _plant(s):
    V1 = ca.fmax(s.Vo / 2 + s.A * s.x, V_MIN)
    V2 = ca.fmax(s.Vo / 2 - s.A * s.x, V_MIN)
    k = s.C1g * s.i_v * ca.sqrt(2 / s.Ps)
    opening = s.i_v >= 0
    q1 = k * ca.if_else(opening, ca.sqrt(ca.fmax(s.Ps - s.P1, 0)), ca.sqrt(ca.fmax(s.P1, 0)))
    q2 = k * ca.if_else(opening, ca.sqrt(ca.fmax(s.P2, 0)), ca.sqrt(ca.fmax(s.Ps - s.P2, 0)))
    leak = s.C2g * (s.P1 - s.P2)
    over = s.x - s.stroke
    under = s.x + s.stroke
    f_stop = ca.if_else(over > 0, s.k_stop * over + s.c_stop * s.v,
                        ca.if_else(under < 0, s.k_stop * under + s.c_stop * s.v, 0))
    f_coulomb = s.coulomb_N * s.v / ca.sqrt(s.v**2 + s.v_coulomb**2)
    second_order = s.valve_hz > 0
    wn = 2 * math.pi * s.valve_hz
    return {
        "x": s.v,
        "v": (s.A * (s.P1 - s.P2) - s.Ksd / s.lT**2 * s.x - s.beq * s.v - f_stop - f_coulomb) / s.m,
        "P1": s.beta / V1 * (q1 - s.A * s.v - leak),
        "P2": s.beta / V2 * (-q2 + s.A * s.v + leak),
        "i_v": ca.if_else(second_order, s.i_v_rate, s.wv * (s.i_c - s.i_v)),
        "i_v_rate": ca.if_else(second_order,
                               wn**2 * (s.i_c - s.i_v) - 2 * s.valve_damping * wn * s.i_v_rate, 0),
    }


def _sensors(s):
    return {"x": s.x, "pm": s.P1 - s.P2, "i_c": s.i_c}


def _controller(s):
    e = s.kpfb * (s.r - s.y_fb)                       # V
    integ_try = s.integ + s.ki * e * T_SAMPLE
    i_try = s.kv * (s.kp * e + integ_try)
    saturated = ca.fabs(i_try) > s.i_rated
    integ_next = ca.if_else(saturated, s.integ, integ_try)
    i_cmd = s.kv * (s.kp * e + integ_next)
    return ca.fmin(ca.fmax(i_cmd, -s.i_rated), s.i_rated), integ_next


def eha_truth() -> TruthSpec:
    """The closed-loop two-chamber EHA truth (PI on the LVDT, saturating amplifier, end stops), RK4
    at T."""
    return TruthSpec(
        name="eha_truth",
        description="closed-loop two-chamber EHA: PI on LVDT, saturating amplifier, valve lag, "
                    "square-root orifices, leakage, flex seal, end stops; RK4 at T",
        states=(Quantity("x", "m", description="piston position"),
                Quantity("v", "m/s", description="piston velocity"),
                Quantity("P1", "Pa", description="chamber 1 pressure"),
                Quantity("P2", "Pa", description="chamber 2 pressure"),
                Quantity("i_v", "A", description="spool position as equivalent current"),
                Quantity("i_v_rate", "A/s", description="spool velocity as equivalent current "
                         "rate (second-order valve; 0 with the first-order lag)")),
        initial=lambda v: [0.0, 0.0, v["Ps"] / 2, v["Ps"] / 2, 0.0, 0.0],
        input=Quantity("i_c", "A", description="coil current from the amplifier"),
        scheduled=(Quantity("Ksd", "N*m/rad", description="flex-seal stiffness"),
                   Quantity("beta", "Pa", description="bulk modulus")),
        constants=TRUTH_CONSTANTS + (COULOMB_SMOOTHING,),
        effects=EFFECTS,
        plant=_plant,
        # ranges: the LVDT spans the +-70 mm stroke (its 10 V full scale, kpfb); the
        # differential transducer +-250 bar, above the 210 bar supply; the current sensor
        # +-25 mA, above the amplifier's +-20 mA saturation
        sensors=(Sensor("x", "lvdt", "m", SENSOR_NOISE_STD["x"], "LVDT", (-0.070, 0.070)),
                 Sensor("pm", "pressure", "Pa", SENSOR_NOISE_STD["pm"],
                        "differential pressure transducer", (-25.0e6, 25.0e6)),
                 Sensor("i_c", "current", "A", SENSOR_NOISE_STD["i_c"], "coil-current sensor",
                        (-0.025, 0.025))),
        sensors_fn=_sensors,
        feedback="x",
        controller=_controller,
        reference_gain=lambda v: v["lT"] * math.pi / 180.0,
        command_unit="deg",
        T=T_SAMPLE,
    )
