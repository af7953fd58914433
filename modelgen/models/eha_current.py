"""``eha_current``: the higher-order estimator the paper leaves to future work, so that a fault
of the coil-current sensor can be isolated.

The paper drives its 3rd-order estimators with the *measured* coil current ``i_c`` and assumes
that sensor never fails, because including it "involves construction of a higher order state
estimator".  With ``i_c`` as a free input a current-sensor fault reaches every estimator (all
flags rise) and a gain error on ``i_c`` looks like a bulk-modulus change (``B31 = 4 beta C1g /
Vo`` multiplies it).  Here the input is the position command ``x_d`` -- known exactly, it is what
the autopilot sends -- and the closed loop is inside the model:

    e    = kpfb (x_d - x)                                            controller error [V]
    i_c  = kv (kp e + integ)                                         amplifier output [A]
    i_v' = wv (i_c - i_v)                                            servo valve lag
    x', v', Pm'                                                      as in ``eha``

so ``i_c`` becomes a *measurement* predicted from the command, beside x and Pm, and a fault of
any of the three sensors disturbs only the estimators that read it.

State choices (argued)
----------------------
* ``i_v`` (valve spool) is an *estimated* state, not a known input state as in ``eha``: it is
  driven by the controller, hence by the estimated position, and its covariance must carry that
  coupling for the pressure and current innovations to correct x.
* The controller runs on the *estimated* position.  The truth's controller reads the LVDT, but a
  model that took the measured x as its input would make the LVDT an input of every estimator and
  an LVDT fault would raise every flag -- the very problem this model removes for the current
  sensor.  With ``x`` estimated, an LVDT fault stays in the estimators that measure x.  (The
  price: an LVDT fault that also corrupts the controller's feedback moves the real actuator away
  from the modelled loop, and every estimator sees it.)
* The PI integrator is an estimated state with known dynamics.  A measurement may only depend on
  the estimator state, and the measured current at sample k contains the command of that sample,
  so the integrator is carried together with the proportional action on the previous command:

      i_0 = kv (integ + kp kpfb x_d[k-1])      i_c = i_0 - kv kp kpfb x       (measurement)

  with the known input state ``x_d_prev`` (``x_d`` of the previous sample, exactly: Euler of
  ``(x_d - x_d_prev) / T``).  The measurement then lags the real amplifier by one sample of the
  command: ``kv kp kpfb (x_d[k] - x_d[k-1])``, at most 1.4 uA for the paper's command against an
  effective current noise of 30 uA.
* The amplifier's saturation at +-i_rated is omitted: the paper's command needs at most about
  8 mA (the start-up step of 0.5 deg) against the rated 20 mA, so it never saturates.

Noise of the current "measurement": the real amplifier follows the *noisy* LVDT reading, so the
measured current carries the LVDT noise through the proportional path (``kv kp kpfb sigma_x`` =
23 uA) on top of the sensor's own 20 uA; the declared std is their root sum square, 30.5 uA.

The bank (chosen with ``ehafdd observability --model eha_current``): every estimator drops one
sensor -- E1 (x, Pm), E2 (x, i_c), E3 (Pm, i_c) -- so each sensor fault leaves exactly one
estimator clean and each process fault raises one parameter's flags everywhere: five distinct
signatures.  See ``docs_models.md`` for the report's numbers.
"""

from __future__ import annotations

import math

from ..params import SENSOR_NOISE_STD, SENSOR_RANGE, TRUTH_CONSTANTS
from ..spec import Estimator, Measurement, ModelSpec, Quantity
from .eha import PARAMETERS, T_SAMPLE, chamber_stiffening, valve_flow

CONTROLLER = ("kv", "kpfb", "kp", "ki")
CONSTANTS = tuple(c for c in TRUTH_CONSTANTS
                  if c.name not in ("stroke", "k_stop", "c_stop", "i_rated"))

STATES = (
    Quantity("x", "m", 1e-3, "piston position", "mm", 1e3),
    Quantity("v", "m/s", 0.1, "piston velocity"),
    Quantity("Pm", "Pa", 1e6, "differential (load) pressure", "MPa", 1e-6),
    Quantity("i_v", "A", 1e-3, "spool position as equivalent current (valve lag)", "mA", 1e3),
    Quantity("i_0", "A", 1e-3, "controller current at x = 0: kv (integ + kp kpfb x_d[k-1])",
             "mA", 1e3),
)
# the command is read like a sensor channel: declared as a Measurement for its range (the
# stroke bounds the commanded position as it bounds the rod)
INPUTS = (Measurement("x_d", "m", 1e-3, "position command (reference r)", "mm", 1e3,
                      range=SENSOR_RANGE["x"]),)
INPUT_STATES = (Quantity("x_d_prev", "m", 1e-3, "position command of the previous sample",
                         "mm", 1e3),)


def current_noise_std() -> float:
    """Std of the current measurement as the model sees it: sensor noise plus LVDT noise through
    the controller's proportional path, ``sqrt(s_i^2 + (kv kp kpfb s_x)^2)``."""
    v = {c.name: c.value for c in CONSTANTS}
    through_lvdt = v["kv"] * v["kp"] * v["kpfb"] * SENSOR_NOISE_STD["x"]
    return math.hypot(SENSOR_NOISE_STD["i_c"], through_lvdt)


MEASUREMENTS = (
    Measurement("x", "m", 1e-3, "LVDT position", "mm", 1e3, sensor="lvdt",
                noise_std=SENSOR_NOISE_STD["x"], range=SENSOR_RANGE["x"]),
    Measurement("pm", "Pa", 1e6, "differential pressure transducer", "MPa", 1e-6,
                sensor="pressure", noise_std=SENSOR_NOISE_STD["pm"], range=SENSOR_RANGE["pm"]),
    Measurement("i_c", "A", 1e-3, "coil-current sensor", "mA", 1e3, sensor="current",
                noise_std=current_noise_std(), range=SENSOR_RANGE["i_c"]),
)
BANK = (
    Estimator("E1", ("x", "pm")),
    Estimator("E2", ("x", "i_c")),
    Estimator("E3", ("pm", "i_c")),
)


def applied_current(s):
    """The amplifier current held over the sample: ``kv (kp e + integ[k+1])`` in the model's
    states, ``integ[k+1] = integ[k] + ki T e`` (the truth's controller update)."""
    e = s.kpfb * (s.x_d - s.x)
    integ = s.i_0 / s.kv - s.kp * s.kpfb * s.x_d_prev
    return s.kv * (s.kp * e + integ + s.ki * T_SAMPLE * e)


def _dynamics(s):
    return {
        "x": s.v,
        "v": (-s.Ksd / s.lT**2 * s.x - s.beq * s.v + s.A * s.Pm) / s.m,
        "Pm": 4 * s.beta / s.Vo * chamber_stiffening(s)
        * (valve_flow(s, s.i_v, True) - s.A * s.v - s.C2g * s.Pm),
        "i_v": s.wv * (applied_current(s) - s.i_v),
        # integrator plus the proportional action's step to the new command (both exact per sample)
        "i_0": s.kv * (s.ki * s.kpfb * (s.x_d - s.x) + s.kp * s.kpfb * (s.x_d - s.x_d_prev) / T_SAMPLE),
    }


def _measure(s):
    return {"x": s.x, "pm": s.Pm, "i_c": s.i_0 - s.kv * s.kp * s.kpfb * s.x}


def _command_memory(s):
    return {"x_d_prev": (s.x_d - s.x_d_prev) / T_SAMPLE}


def eha_current() -> ModelSpec:
    """The EHA closed loop from the command x_d: controller and valve in the model, i_c measured
    beside x and Pm."""
    return ModelSpec(
        name="eha_current",
        description="EHA closed loop from the command x_d: PI controller and servo valve inside "
                    "the model, 5th order + Ksd, beta; i_c measured beside x and Pm",
        states=STATES,
        parameters=PARAMETERS,
        inputs=INPUTS,
        input_states=INPUT_STATES,
        input_dynamics=_command_memory,
        measurements=MEASUREMENTS,
        constants=CONSTANTS,
        dynamics=_dynamics,
        measure=_measure,
        bank=BANK,
        T=T_SAMPLE,
        truth="eha_truth",
        notes=("i_c is predicted from the command one sample late (at most 1.4 uA for the "
               "paper's command); the amplifier saturation is not modelled",),
    )
