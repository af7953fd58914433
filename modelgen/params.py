"""The EHA parameter set: one place for every physical value, with its unit and its reason.

Values are SI.  The paper gives beta and Ksd; the rest is a set checked for physical consistency
for a flex-nozzle actuator (hydraulic natural frequency near 46 Hz, closed-loop bandwidth near
7 Hz; :func:`hydraulic_natural_frequency_hz` and the tests check the first).
"""

from __future__ import annotations

import math

from .spec import Constant

G0 = 9.80665                      # m/s^2, standard gravity (kgf -> N)
KGF_PER_CM2 = G0 * 1e4            # Pa per kgf/cm^2
KGFM_PER_DEG = G0 * 180.0 / math.pi   # N*m/rad per kgf*m/deg

L_T = 0.80
J_O = 600.0

EHA_CONSTANTS: tuple[Constant, ...] = (
    Constant("lT", L_T, "m", "torque arm from nozzle pivot to actuator rod (flex-nozzle geometry)"),
    Constant("m", J_O / L_T**2, "kg", "equivalent load mass Jo/lT^2 with nozzle inertia Jo = 600 kg*m^2"),
    Constant("A", 4.5e-3, "m^2", "piston area: 21 MPa on it gives 94 kN, margin over the seal and inertia loads"),
    Constant("Vo", 7.28e-4, "m^3", "entrapped oil volume: places the hydraulic resonance near 46 Hz"),
    Constant("beq", 6.0e4, "N*s/m", "viscous friction of the flex seal and rod seals, damping ratio about 0.1"),
    Constant("C1g", 0.1257, "m^3/s/A", "servo valve flow gain at zero load pressure (151 L/min at rated 20 mA)"),
    Constant("C2g", 2.0e-11, "m^3/s/Pa", "flow-pressure coefficient (valve centre leakage plus piston leakage)"),
    Constant("Ps", 21.0e6, "Pa", "supply pressure of the hydraulic power unit"),
    Constant("wv", 503.0, "rad/s", "servo valve bandwidth as an effective first-order lag, 80 Hz "
             "(a second-order valve is matched by the lag of equal group delay; calibrated)"),
    Constant("Ksd_nom", 800.0 * KGFM_PER_DEG, "N*m/rad", "nominal flex-seal stiffness, 800 kgf*m/deg (paper)",
             "kgf*m/deg", 1.0 / KGFM_PER_DEG),
    Constant("beta_nom", 7000.0 * KGF_PER_CM2, "Pa", "nominal bulk modulus, 7000 kgf/cm^2 (paper)",
             "kgf/cm^2", 1.0 / KGF_PER_CM2),
)

# The estimator's Coulomb friction: nominal 0 (the datasheet knows none), calibrated from a
# recording; the model uses the algebraic smoothed sign ``v / sqrt(v^2 + v_coulomb^2)`` so the
# EKF Jacobian and the calibration gradient exist at v = 0.
ESTIMATOR_EXTRA_CONSTANTS: tuple[Constant, ...] = (
    Constant("Fc", 0.0, "N", "Coulomb friction of the seals (nominal 0; calibrated)"),
    Constant("v_coulomb", 0.5e-3, "m/s", "velocity scale of the smoothed Coulomb sign "
             "v / sqrt(v^2 + v_coulomb^2): 0.5 mm/s, 0.4 % of the paper's peak rod speed; the "
             "EKF Jacobian's friction slope Fc / (m v_coulomb) is 1.3e3 1/s at 600 N (x T = 0.013)"),
)

# The servo valve as the second-order system of a datasheet (model ``eha_valve2``).  Nominals:
# the project's datasheet valve is the 80 Hz first-order lag (wv, the nominal truth's); the
# second-order valve that matches it is overdamped -- group delay 2 zeta / wn = 2.0 ms = 1 / wv,
# and zeta = 1.3, where the pressure-only estimator E3 reads beta at 1.01x on the nominal truth
# (zeta 0.8: 1.8x, zeta 1.0: 1.45x, zeta 1.5: 0.94x, eha: 0.92x; E3 sees the valve's phase near
# the 46 Hz hydraulic mode).  A real valve's values come from calibration (docs/calibration.md).
VALVE2_CONSTANTS: tuple[Constant, ...] = (
    Constant("valve_wn", 1300.0, "rad/s", "servo valve natural frequency, 207 Hz (overdamped: "
             "poles at 610 and 2770 rad/s; -3 dB at 93 Hz, group delay 2 zeta / wn = 2.0 ms "
             "as the first-order 80 Hz lag's; calibrated)"),
    Constant("valve_zeta", 1.3, "1", "servo valve damping ratio (matches the 80 Hz lag, see "
             "above; calibrated where the recording shows the valve's transient)"),
)

# Which estimator constants calibration may move, and in which physical range (SI).  Held: lT
# (geometry; only Ksd/lT^2 is seen), Ps (measured by the power unit; weakly seen through the
# orifice factor), v_coulomb (a smoothing choice), and the augmented parameters' nominals Ksd_nom
# and beta_nom (datasheet values: calibrating them would absorb a fault into the nominal).
CALIBRATION_BOUNDS: dict[str, tuple[float, float]] = {
    "m": (0.5 * J_O / L_T**2, 2.0 * J_O / L_T**2),
    "A": (0.8 * 4.5e-3, 1.25 * 4.5e-3),
    # Vo is geometry (chambers and lines, a few percent from the drawings), but with beta_nom held
    # the fitted Vo is Vo * beta_nom / beta of the unit's oil: a healthy oil's effective bulk
    # modulus is 0.7-1.1 of the datasheet's (entrained air, temperature, hoses), so 0.7-1.5 x.
    # A unit whose beta is already half nominal (Vo 2 x) is outside: calibration refuses it.
    "Vo": (0.7 * 7.28e-4, 1.5 * 7.28e-4),
    "beq": (0.1 * 6.0e4, 5.0 * 6.0e4),
    "C1g": (0.5 * 0.1257, 2.0 * 0.1257),
    "C2g": (0.0, 50 * 2.0e-11),
    "wv": (0.2 * 503.0, 3.0 * 503.0),
    "Fc": (-2.0e3, 2.0e4),
    # the second-order valve: 32-480 Hz (RK4 of the calibration at 100 us: wn h <= 0.3, and
    # 2 zeta wn h <= 1.5 inside RK4's real stability limit 2.78) and a damping from lightly damped
    # to overdamped
    "valve_wn": (200.0, 3000.0),
    "valve_zeta": (0.3, 2.5),
}

TRUTH_CONSTANTS: tuple[Constant, ...] = EHA_CONSTANTS + (
    Constant("stroke", 0.070, "m", "rod stroke limit +-70 mm (+-5 deg of nozzle angle)"),
    Constant("k_stop", 5.0e8, "N/m", "end-stop contact stiffness (stiff, still resolved by RK4 at 10 us)"),
    Constant("c_stop", 2.0e5, "N*s/m", "end-stop contact damping (about 0.15 of critical)"),
    Constant("kv", 2.0e-3, "A/V", "current amplifier transconductance"),
    Constant("i_rated", 0.020, "A", "servo valve rated current; the amplifier saturates at +-i_rated"),
    Constant("kpfb", 143.2, "V/m", "LVDT feedback gain: 70 mm gives 10 V"),
    Constant("kp", 4.0, "1", "PI controller proportional gain"),
    Constant("ki", 40.0, "1/s", "PI controller integral gain"),
)

SENSOR_NOISE_STD = {
    "x": 20e-6,      # m, LVDT, per sample
    "pm": 0.05e6,    # Pa, differential pressure transducer, per sample
    "i_c": 0.02e-3,  # A, coil-current sensor, per sample
}


def _value(constants: tuple[Constant, ...], name: str) -> float:
    return next(c.value for c in constants if c.name == name)


# Declared plausible ranges of the sensor channels (SI): a reading outside is impossible for the
# plant and its sensor, so a monitor treats it as a missing sample (spec R1).  Each is twice the
# physical limit the plant's own constants set, so that no simulated case -- fault-free, or with
# the examples' zero, stuck, bias, drift and gain sensor faults -- leaves it (the widest seen on
# the shipped truth: i_c 9.4 mA, x 21.6 mm with an LVDT drift, pm 9.0 MPa, p1 15.1 MPa, in the
# paper's cases and other modes; the campaigns' largest drifts add 20 mm and 20 MPa), while a
# garbage value (1e30 A, a wrapped ADC word) is far outside.  Each contains the truth's sensor
# span (modelgen/models/eha_truth.py: x +-70 mm, pm +-25 MPa, i_c +-25 mA; eha_leakage's chambers
# 0 .. 25 MPa), so a saturated reading is inside too.
RANGE_MARGIN = 2.0
_STROKE = _value(TRUTH_CONSTANTS, "stroke")      # the end stops bound the rod at +-70 mm
_I_RATED = _value(TRUTH_CONSTANTS, "i_rated")    # the amplifier saturates the coil at +-20 mA
_PS = _value(EHA_CONSTANTS, "Ps")                # no chamber leaves tank (0) .. supply (21 MPa)
SENSOR_RANGE: dict[str, tuple[float, float]] = {
    # LVDT position and position command: +-2 x stroke = +-140 mm
    "x": (-RANGE_MARGIN * _STROKE, RANGE_MARGIN * _STROKE),
    # coil current: +-2 x rated current = +-40 mA
    "i_c": (-RANGE_MARGIN * _I_RATED, RANGE_MARGIN * _I_RATED),
    # differential pressure P1 - P2 within +-Ps: +-2 Ps = +-42 MPa
    "pm": (-RANGE_MARGIN * _PS, RANGE_MARGIN * _PS),
    # a chamber pressure within [0, Ps]: that span twice about its centre, -Ps/2 .. 3 Ps/2
    "p_chamber": (0.5 * _PS - RANGE_MARGIN * 0.5 * _PS, 0.5 * _PS + RANGE_MARGIN * 0.5 * _PS),
}


def hydraulic_natural_frequency_hz(values: dict[str, float] | None = None) -> float:
    """Undamped natural frequency of oil column plus flex seal on the load mass, in Hz.

    Notes
    -----
    ``w_n^2 = (4 beta A^2 / Vo + Ksd / lT^2) / m``.
    """
    v = {c.name: c.value for c in EHA_CONSTANTS} if values is None else values
    k_h = 4 * v["beta_nom"] * v["A"] ** 2 / v["Vo"] + v["Ksd_nom"] / v["lT"] ** 2
    return math.sqrt(k_h / v["m"]) / (2 * math.pi)
