"""The EHA truth model: the full-order closed loop the estimators are tested against.

Independent of the estimator model: two chambers with position-dependent volumes, a critical-centre
servo valve with square-root orifice flow from the supply to each chamber (first-order spool lag),
internal leakage, the piston/nozzle with flex-seal stiffness, inertia, friction and end stops, and a
digital PI controller on the LVDT reading driving a current amplifier that saturates at the rated
current (conditional-integration anti-windup).  RK4 at the sample period.  At mid-stroke with
P1 + P2 = Ps it reduces to the estimator model's lumped equations, which is what makes the bank's
job possible -- and the remaining differences (volumes, per-chamber orifices, saturation, stops)
are what it must be robust to.
"""

from __future__ import annotations

import math

import casadi as ca

from ..params import SENSOR_NOISE_STD, TRUTH_CONSTANTS
from ..spec import Quantity
from ..truth import Sensor, TruthSpec
from .eha import T_SAMPLE

V_MIN = 1e-6   # m^3, floor of a chamber volume (the end stops keep the piston well away from it)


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
    return {
        "x": s.v,
        "v": (s.A * (s.P1 - s.P2) - s.Ksd / s.lT**2 * s.x - s.beq * s.v - f_stop) / s.m,
        "P1": s.beta / V1 * (q1 - s.A * s.v - leak),
        "P2": s.beta / V2 * (-q2 + s.A * s.v + leak),
        "i_v": s.wv * (s.i_c - s.i_v),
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
    return TruthSpec(
        name="eha_truth",
        description="closed-loop two-chamber EHA: PI on LVDT, saturating amplifier, valve lag, "
                    "square-root orifices, leakage, flex seal, end stops; RK4 at T",
        states=(Quantity("x", "m", description="piston position"),
                Quantity("v", "m/s", description="piston velocity"),
                Quantity("P1", "Pa", description="chamber 1 pressure"),
                Quantity("P2", "Pa", description="chamber 2 pressure"),
                Quantity("i_v", "A", description="spool position as equivalent current")),
        initial=lambda v: [0.0, 0.0, v["Ps"] / 2, v["Ps"] / 2, 0.0],
        input=Quantity("i_c", "A", description="coil current from the amplifier"),
        scheduled=(Quantity("Ksd", "N*m/rad", description="flex-seal stiffness"),
                   Quantity("beta", "Pa", description="bulk modulus")),
        constants=TRUTH_CONSTANTS,
        plant=_plant,
        sensors=(Sensor("x", "lvdt", "m", SENSOR_NOISE_STD["x"], "LVDT"),
                 Sensor("pm", "pressure", "Pa", SENSOR_NOISE_STD["pm"], "differential pressure transducer"),
                 Sensor("i_c", "current", "A", SENSOR_NOISE_STD["i_c"], "coil-current sensor")),
        sensors_fn=_sensors,
        feedback="x",
        controller=_controller,
        reference_gain=lambda v: v["lT"] * math.pi / 180.0,
        command_unit="deg",
        T=T_SAMPLE,
    )
