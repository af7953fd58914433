"""``eha_flow_valve2`` with the viscous friction as a fourth random walk: a nuisance parameter.

Viscous friction follows the oil's viscosity, which follows its temperature (about 3 % per degC
for a mineral hydraulic oil near 40 degC), so a unit calibrated in the morning runs the afternoon
with ``beq`` 10 % off.  The paper's bank cannot tell that from the flex seal: ``beq v`` and
``Ksd x / lT^2`` both load the piston, and E1's and E2's Ksd swing by the fleet's friction drift
(examples/campaign-fleet-drift.toml; docs/robustness.md).  Here every estimator carries ``kb``,
the friction as a multiple of the calibrated ``beq``, as a random walk, as ``eha_flow`` carries
the flow gain: the drift moves ``kb`` and leaves Ksd alone, and a change of friction beyond its
threshold is a fault of its own (``friction``, flags ``VB``).

    ehafdd design examples/campaign-fleet-drift.toml --model examples/models/eha_friction.py \\
        --bank examples/banks/eha_friction-drift.toml --out out/fleet-friction.toml

A model file defines ``model()`` (or ``MODELS``) returning a ModelSpec; this one builds on a
shipped model, so a change of ``eha_flow_valve2`` carries over.
"""

import dataclasses
import json

from modelgen.models.eha_flow import eha_flow_valve2
from modelgen.spec import AugmentedParameter, Constant, Symbols

FRICTION = AugmentedParameter(
    "kb", "1", 1.0, "viscous friction as a multiple of the calibrated beq", nominal="kb_nom",
    bounds=(0.2, 5.0), fault="friction", flag="VB")


def _tuning(base) -> dict:
    """The base model's declared tuning for this model, with kb: it starts at the calibrated
    beq with the day's friction drift (+-10 %: p0 std 0.1) and walks slowly (as kq)."""
    tuning = json.loads(json.dumps(base.tuning))
    tuning["model"] = "eha_friction"
    tuning.setdefault("filter", {}).setdefault("q_rate", {})["kb"] = 0.005
    tuning["filter"].setdefault("p0_std", {})["kb"] = 0.1
    tuning.setdefault("residuals", {}).setdefault("threshold", {})["kb"] = 0.3
    return tuning


def model():
    base = eha_flow_valve2()

    def dynamics(s):
        scaled = dict(vars(s))
        scaled["beq"] = s.kb * s.beq            # the friction the oil gives now
        return base.dynamics(Symbols(scaled))

    return dataclasses.replace(
        base, name="eha_friction",
        description=base.description + ", viscous friction kb as a fourth random walk",
        parameters=base.parameters + (FRICTION,),
        constants=base.constants + (Constant("kb_nom", 1.0, "1", "nominal friction: the "
                                             "calibrated beq itself"),),
        dynamics=dynamics, tuning=_tuning(base),
        notes=base.notes + ("kb multiplies beq in the piston's force balance; its flags VB "
                            "isolate a friction change (oil temperature, seal wear)",))
