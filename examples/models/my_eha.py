"""A model of your own, declared outside the package: the paper's 3rd-order EHA (eq. 2.2) with
two corrections -- the servo valve's first-order lag between the measured coil current and the
spool, and the square-root law of the valve's orifices -- but the lumped oil column of the paper
(the shipped ``eha`` also corrects the column's stiffness for the two chambers).

    ehafdd observability --model examples/models/my_eha.py --config examples/models/my_eha.toml
    ehafdd generate --model examples/models/my_eha.py --out out/generated
    ehafdd generate --model examples/models/my_eha.py --out out/generated --check
    EHAFDD_GENERATED_DIR=out/generated ehafdd study examples/models/my-eha-lvdt-failure.toml \
        --config examples/models/my_eha.toml --out out/my_eha/lvdt

A model file defines ``model()`` (or ``MODELS = {name: builder}``) returning a ModelSpec.
"""

import casadi as ca

from modelgen.params import EHA_CONSTANTS, KGF_PER_CM2, KGFM_PER_DEG, SENSOR_NOISE_STD
from modelgen.spec import AugmentedParameter, Estimator, Measurement, ModelSpec, Quantity


def dynamics(s):
    """Continuous-time derivatives in SI; ``s`` has every declared name as a CasADi symbol."""
    load = ca.fmax(1 - ca.sign(s.i_v) * s.Pm / s.Ps, 1e-6)     # orifice: Q ~ i sqrt(dP)
    return {
        "x": s.v,
        "v": (-s.Ksd / s.lT**2 * s.x - s.beq * s.v + s.A * s.Pm) / s.m,
        "Pm": 4 * s.beta / s.Vo * (s.C1g * s.i_v * ca.sqrt(load) - s.A * s.v - s.C2g * s.Pm),
    }


def model() -> ModelSpec:
    return ModelSpec(
        name="my_eha",
        description="EHA, paper's eq. 2.2 with the servo valve lag and square-root orifices",
        states=(Quantity("x", "m", 1e-3, "piston position", "mm", 1e3),
                Quantity("v", "m/s", 0.1, "piston velocity"),
                Quantity("Pm", "Pa", 1e6, "differential pressure", "MPa", 1e-6)),
        parameters=(
            AugmentedParameter("Ksd", "N*m/rad", 800 * KGFM_PER_DEG, "flex-seal stiffness",
                               "kgf*m/deg", 1 / KGFM_PER_DEG, nominal="Ksd_nom",
                               bounds=(0.05, 20.0), fault="flex_seal", flag="FS"),
            AugmentedParameter("beta", "Pa", 7000 * KGF_PER_CM2, "bulk modulus", "kgf/cm^2",
                               1 / KGF_PER_CM2, nominal="beta_nom", bounds=(0.02, 5.0),
                               fault="bulk_modulus", flag="BM")),
        inputs=(Quantity("i_c", "A", 1e-3, "coil current (measured)", "mA", 1e3),),
        input_states=(Quantity("i_v", "A", 1e-3, "spool position as equivalent current"),),
        input_dynamics=lambda s: {"i_v": s.wv * (s.i_c - s.i_v)},
        measurements=(
            Measurement("x", "m", 1e-3, "LVDT", "mm", 1e3, sensor="lvdt",
                        noise_std=SENSOR_NOISE_STD["x"]),
            Measurement("pm", "Pa", 1e6, "pressure transducer", "MPa", 1e-6,
                        sensor="pressure", noise_std=SENSOR_NOISE_STD["pm"])),
        constants=EHA_CONSTANTS,
        dynamics=dynamics,
        measure=lambda s: {"x": s.x, "pm": s.Pm},
        bank=(Estimator("E1", ("x", "pm")), Estimator("E2", ("x",)), Estimator("E3", ("pm",))),
        T=10e-6,
        truth="eha_truth",           # the fault studies' truth model (shipped)
    )
