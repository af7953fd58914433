"""``eha_flow``: the paper's bank with the servo valve's flow gain as a third random walk.

The robustness report (``ehafdd observability``) says which constant the paper's bank cannot
afford to get wrong: the valve flow gain ``C1g`` (and the piston area ``A``), by about 0.7 %.  A
valve's flow gain drifts by several percent with oil temperature and wears down with use, so no
calibration holds it that closely for long.  Here it is estimated instead: every estimator
carries ``kq``, the flow gain as a multiple of the (calibrated) ``C1g``, as a random walk, so the
flow term of the pressure equation is ``kq C1g i_v sqrt(...)``.  A drift of ``C1g`` then moves
``kq`` by the same amount and leaves Ksd and beta alone, and a valve whose flow gain has changed
beyond its threshold is a fault of its own (``flow_gain``, flags ``FG``) in the D-matrix.

Everything else is ``eha``'s (derived from its spec, so a change of ``eha`` carries over); the
bank is tuned beside it (``configs/eha_flow.toml``).  ``eha_flow_valve2`` is the same on
``eha_valve2`` (the second-order servo valve).  Measured in docs/robustness.md.
"""

from __future__ import annotations

import dataclasses

from ..spec import AugmentedParameter, Constant, ModelSpec, Symbols
from .eha import make_eha

FLOW_GAIN = AugmentedParameter(
    "kq", "1", 1.0, "valve flow gain as a multiple of the calibrated C1g", nominal="kq_nom",
    bounds=(0.2, 5.0), fault="flow_gain", flag="FG")


def with_flow_gain(base: ModelSpec) -> ModelSpec:
    """``base`` with the flow gain ``kq`` as a further random walk multiplying ``C1g``."""

    def dynamics(s):
        scaled = dict(vars(s))
        scaled["C1g"] = s.kq * s.C1g            # the flow gain the valve has now
        return base.dynamics(Symbols(scaled))

    return dataclasses.replace(
        base,
        description=base.description + ", valve flow gain kq as a third random walk",
        parameters=base.parameters + (FLOW_GAIN,),
        constants=base.constants + (Constant("kq_nom", 1.0, "1", "nominal flow gain: the "
                                             "calibrated C1g itself"),),
        dynamics=dynamics,
        notes=base.notes + ("kq multiplies C1g in the valve flow; its flags FG isolate a "
                            "flow-gain change (valve wear, contamination, temperature)",))


def eha_flow() -> ModelSpec:
    """``eha`` with the valve flow gain ``kq`` (a multiple of ``C1g``) as a third random walk and
    fault ``flow_gain``."""
    return with_flow_gain(make_eha("eha_flow"))


def eha_flow_valve2() -> ModelSpec:
    """``eha_valve2`` (the servo valve as a second-order system, calibratable) with ``kq``: the
    model a fleet calibrates per unit and then runs through the day's drift of the flow gain."""
    return with_flow_gain(make_eha("eha_flow_valve2", valve="second_order"))
