"""A second actuator class, not hydraulic: an electromechanical actuator (EMA).

A permanent-magnet DC motor (winding resistance R, inductance L, torque / back-EMF constant
K_t = K_e) drives a load through a gearbox (ratio N); the load has inertia J (the motor's rotor
reflected through the gearbox included), viscous friction b and a spring (a centring spring or an
aerodynamic hinge moment, k_s).  The known input is the voltage the drive applies, ``V``; the
sensors are the winding current ``i`` and an encoder on the load shaft, ``theta``::

    L di/dt      = V - R i - K_e N omega
    J domega/dt  = N K_t i - b omega - k_s theta
    dtheta/dt    = omega

R (winding faults, a loose connection, heating) and b (a dry or contaminated gearbox, a jammed
bearing) are monitored as random walks, by the paper's three-estimator layout: E1 uses both
sensors, E2 the encoder, E3 the current.  Each sensor fault leaves one estimator clean.

The truth model (``TRUTHS``) is the closed loop: a digital PI position controller on the encoder
reading drives a voltage amplifier that saturates at the supply; the plant adds what the
estimator model leaves out: Coulomb friction of the gearbox, encoder quantisation (12 bits per
turn over its range) and the amplifier's saturation.  The naming contract that ``ehafdd
generate`` checks: the model's measurements ``theta`` and ``i`` are columns of the truth's
sensors with the same sensor names (``encoder``, ``current``), its input ``V`` is the column of
the truth's input sensor, its random walks ``R`` and ``b`` are the truth's scheduled parameters
(with the constants ``R_nom``, ``b_nom``).

    ehafdd generate --model ema.py
    ehafdd observability --model ema.py --md out/ema/observability.md
    ehafdd study ema-encoder-failure.toml --model ema.py --out out/ema/encoder

(docs/your-own-actuator.md walks through every command.)
"""

import math

import casadi as ca

from modelgen.spec import (AugmentedParameter, Constant, Estimator, Measurement, ModelSpec,
                           Quantity)
from modelgen.truth import Effect, Sensor, TruthSpec

T = 1e-4                # s, 10 kHz: the current loop's time constant L / R is 1 ms
DEG = math.pi / 180.0

# -- constants: a 24 V servo motor, a 50:1 gearbox, a spring-loaded control surface ----------------
CONSTANTS = (
    Constant("R_nom", 1.2, "ohm", "winding resistance at 20 C (datasheet)"),
    Constant("b_nom", 0.8, "N*m*s/rad", "viscous friction of gearbox and load, at the load shaft"),
    Constant("L", 1.0e-3, "H", "winding inductance (datasheet)"),
    Constant("Kt", 0.05, "N*m/A", "torque constant = back-EMF constant in V*s/rad (SI)"),
    Constant("N", 50.0, "1", "gear ratio, motor turns per load turn"),
    Constant("J", 0.035, "kg*m^2", "load inertia plus the rotor's 1e-5 kg*m^2 times N^2, at the "
             "load shaft"),
    Constant("k_s", 20.0, "N*m/rad", "spring load at the load shaft", calibrate=(10.0, 40.0)),
)
CONTROL_CONSTANTS = (
    Constant("kp", 100.0, "V/rad", "PI controller: proportional gain"),
    Constant("ki", 400.0, "V/(rad*s)", "PI controller: integral gain"),
    Constant("V_max", 24.0, "V", "supply voltage: the amplifier saturates at +-V_max"),
)

NOISE = {"theta": 2.0e-4, "i": 0.02, "V": 0.01}      # sensor noise std per sample, SI
RANGE = {"theta": (-math.pi, math.pi), "i": (-15.0, 15.0), "V": (-30.0, 30.0)}


def dynamics(s):
    """Continuous-time derivatives in SI (``s`` holds every declared name as a CasADi symbol)."""
    return {
        "theta": s.omega,
        "omega": (s.N * s.Kt * s.i - s.b * s.omega - s.k_s * s.theta) / s.J,
        "i": (s.V - s.R * s.i - s.Kt * s.N * s.omega) / s.L,
    }


def model() -> ModelSpec:
    """The EMA estimator model: theta, omega, i plus the random walks R and b; bank E1 (theta, i),
    E2 (theta), E3 (i)."""
    return ModelSpec(
        name="ema",
        description="EMA: DC motor, gearbox, spring load; R and b random walks",
        states=(Quantity("theta", "rad", 0.1, "load angle", "deg", 1 / DEG),
                Quantity("omega", "rad/s", 1.0, "load angular velocity"),
                Quantity("i", "A", 1.0, "winding current")),
        parameters=(
            AugmentedParameter("R", "ohm", 1.2, "winding resistance", nominal="R_nom",
                               bounds=(0.2, 5.0), fault="winding", flag="WR"),
            AugmentedParameter("b", "N*m*s/rad", 0.8, "viscous friction", nominal="b_nom",
                               bounds=(0.05, 20.0), fault="friction", flag="VF")),
        inputs=(Measurement("V", "V", 1.0, "motor voltage (the drive's command)",
                            sensor="voltage", noise_std=NOISE["V"], range=RANGE["V"]),),
        measurements=(
            Measurement("theta", "rad", 0.1, "load-shaft encoder", "deg", 1 / DEG,
                        sensor="encoder", noise_std=NOISE["theta"], range=RANGE["theta"]),
            Measurement("i", "A", 1.0, "winding current sensor", sensor="current",
                        noise_std=NOISE["i"], range=RANGE["i"])),
        constants=CONSTANTS,
        dynamics=dynamics,
        measure=lambda s: {"theta": s.theta, "i": s.i},
        bank=(Estimator("E1", ("theta", "i")), Estimator("E2", ("theta",)),
              Estimator("E3", ("i",))),
        T=T,
        truth="ema_truth",
        tuning=TUNING,
    )


# The bank's tuning (the structure of a bank configuration file; scaled units: theta in 0.1 rad,
# omega in rad/s, i in A, R and b as multiples of their nominals).
TUNING = {
    "filter": {"q_rate": {"theta": 0.001, "omega": 0.01, "i": 0.01, "R": 0.3, "b": 0.3},
               "p0_std": {"theta": 0.1, "omega": 0.1, "i": 0.1, "R": 0.3, "b": 0.3},
               "r_std": {"theta": NOISE["theta"], "i": NOISE["i"]},
               # E3 sees R and b only through the back-EMF: a lower gain and slower random
               # walks keep its noise-driven bias small (at the sensor's own 0.02 A its b
               # estimate falls to the bound in a fault-free run)
               "E3": {"r_std": {"i": 0.1}, "q_rate": {"R": 0.1, "b": 0.1}}},
    "residuals": {"threshold": {"R": 0.25, "b": 0.35}, "persistence_s": 0.02,
                  "clear_s": 0.02, "settle_s": 0.05, "warmup_s": 0.2},
}


# -- the truth: the closed loop the bank is tested against ----------------------------------------

def _plant(s):
    friction = s.coulomb_Nm * s.omega / ca.sqrt(s.omega**2 + 0.01**2)
    return {
        "theta": s.omega,
        "omega": (s.N * s.Kt * s.i - s.b * s.omega - s.k_s * s.theta - friction) / s.J,
        "i": (s.V - s.R * s.i - s.Kt * s.N * s.omega) / s.L,
    }


def _controller(s):
    """PI on the encoder reading, the integrator held while the amplifier saturates."""
    e = s.r - s.y_fb
    integ_try = s.integ + s.ki * e * T
    v_try = s.kp * e + integ_try
    integ_next = ca.if_else(ca.fabs(v_try) > s.V_max, s.integ, integ_try)
    return ca.fmin(ca.fmax(s.kp * e + integ_next, -s.V_max), s.V_max), integ_next


def truth() -> TruthSpec:
    """The EMA's closed loop: PI on the encoder, saturating amplifier, Coulomb friction; RK4."""
    return TruthSpec(
        name="ema_truth",
        description="closed-loop EMA: PI on the encoder, saturating voltage amplifier, DC motor, "
                    "gearbox, spring load, Coulomb friction (run-time effect); RK4 at T",
        states=(Quantity("theta", "rad", description="load angle"),
                Quantity("omega", "rad/s", description="load angular velocity"),
                Quantity("i", "A", description="winding current")),
        initial=lambda v: [0.0, 0.0, 0.0],
        input=Quantity("V", "V", description="motor voltage from the amplifier"),
        scheduled=(Quantity("R", "ohm", description="winding resistance"),
                   Quantity("b", "N*m*s/rad", description="viscous friction")),
        constants=CONSTANTS + CONTROL_CONSTANTS,
        effects=(Effect("coulomb_Nm", "N*m", 0.0, "nonneg", "Coulomb friction torque of the "
                        "gearbox at the load shaft, smoothed sign omega / sqrt(omega^2 + 0.01^2)",
                        maximum=5.0),),
        plant=_plant,
        sensors=(Sensor("theta", "encoder", "rad", NOISE["theta"], "load-shaft encoder",
                        RANGE["theta"]),
                 Sensor("i", "current", "A", NOISE["i"], "winding current sensor", RANGE["i"]),
                 Sensor("V", "voltage", "V", NOISE["V"], "motor voltage", RANGE["V"])),
        sensors_fn=lambda s: {"theta": s.theta, "i": s.i, "V": s.V},
        feedback="theta",
        controller=_controller,
        reference_gain=lambda v: DEG,          # the command is in degrees of the load angle
        command_unit="deg",
        reference=Quantity("theta_d", "rad", description="load-angle reference"),
        T=T,
        n_sub=2,
    )


MODELS = {"ema": model}
TRUTHS = {"ema_truth": truth}
