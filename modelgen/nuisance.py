"""Constants estimated as nuisance random walks: a model variant that follows a declared drift.

A constant that drifts in service (viscous friction with oil temperature, leakage, the valve's
flow gain) moves the bank's fault parameters when the model holds it fixed.  The variant made
here carries it as ``k_<c>``, a multiple of the calibrated value, in every estimator: a random
walk started at 1 with the declared drift as its prior std (``p0_std``), walking slowly
(``q_rate``), so the drift moves ``k_<c>`` and leaves the fault parameters alone; a change of the
constant beyond ``k_<c>``'s threshold is a fault of its own (``<c>_change``, flags ``K<..>``).
``examples/models/eha_friction.py`` is this, written by hand for ``beq``.

:func:`random_walk_variant` builds the spec; :func:`variant_file_text` writes a model file that
builds it (what ``ehafdd design --nuisance`` writes into its work folder, so that every verb --
campaign, calibrate, export -- takes the variant as any model file).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Mapping

from .errors import ModelSpecError
from .spec import AugmentedParameter, Constant, ModelSpec, Symbols

Q_RATE = 0.005          # /sqrt(s): the walk of a multiple that drifts over minutes (as kq, kb)
BOUNDS = (0.2, 5.0)     # the multiple's plausibility range


def _flag(constant: str, taken: set[str]) -> str:
    """A flag code for ``k_<constant>``: ``K`` and the constant's letters, as few as unique."""
    letters = "".join(ch for ch in constant.upper() if ch.isalnum())
    for n in range(1, len(letters) + 1):
        code = "K" + letters[:n]
        if code not in taken:
            return code
    i = 2
    while f"K{letters}{i}" in taken:
        i += 1
    return f"K{letters}{i}"


def random_walk_variant(base: ModelSpec | str, drifts: Mapping[str, float],
                        q_rate: float = Q_RATE) -> ModelSpec:
    """``base`` with each constant of ``drifts`` estimated as a random walk.

    Parameters
    ----------
    base : ModelSpec or str
        The model (a shipped name or a model file, as ``--model`` takes it).
    drifts : mapping
        Constant name -> its declared relative drift (0.1: +-10 %): the walk's prior std and
        the floor of its threshold (twice the drift, at least 0.3).
    q_rate : float
        The walks' rate, /sqrt(s).

    Raises
    ------
    ModelSpecError
        An unknown constant, one that is zero, or one already an augmented parameter's nominal.
    """
    if isinstance(base, str):
        from .cli import resolve_model
        base = resolve_model(base)
    if not drifts:
        raise ModelSpecError(f"{base.name}: name at least one constant to estimate",
                             field="nuisance")
    values = base.constant_values()
    nominals = {p.nominal for p in base.parameters}
    params, consts = list(base.parameters), list(base.constants)
    taken = {p.flag for p in base.parameters}
    tuning = json.loads(json.dumps(dict(base.tuning)))
    walks = {}
    for c, drift in drifts.items():
        if c not in values:
            raise ModelSpecError(f"{base.name} has no constant {c!r}; expected one of "
                                 f"{', '.join(sorted(values))}", field="nuisance")
        if c in nominals or values[c] == 0:
            raise ModelSpecError(f"{base.name}.{c}: a parameter's nominal or a zero constant "
                                 "cannot be estimated as a multiple of itself", field="nuisance")
        if not (drift > 0 and math.isfinite(drift)):
            raise ModelSpecError(f"{c}: expected a drift > 0, got {drift!r}", field="nuisance")
        k = f"k_{c}"
        flag = _flag(c, taken)
        taken.add(flag)
        params.append(AugmentedParameter(
            k, "1", 1.0, f"{c} as a multiple of its calibrated value (a nuisance random walk)",
            nominal=f"{k}_nom", bounds=BOUNDS, fault=f"{c}_change", flag=flag))
        consts.append(Constant(f"{k}_nom", 1.0, "1", f"nominal {k}: the calibrated {c} itself"))
        walks[c] = k
        filt = tuning.setdefault("filter", {})
        filt.setdefault("q_rate", {})[k] = q_rate
        filt.setdefault("p0_std", {})[k] = float(drift)
        tuning.setdefault("residuals", {}).setdefault("threshold", {})[k] = max(2 * drift, 0.3)

    def scaled(build):
        if build is None:
            return None

        def wrapped(s):
            d = dict(vars(s))
            for c, k in walks.items():
                d[c] = d[k] * d[c]           # the constant as the plant has it now
            return build(Symbols(d))
        return wrapped

    name = f"{base.name}_rw_" + "_".join(walks)
    tuning["model"] = name
    return dataclasses.replace(
        base, name=name,
        description=base.description + "; " + ", ".join(walks) + " as random walks",
        parameters=tuple(params), constants=tuple(consts),
        dynamics=scaled(base.dynamics), measure=scaled(base.measure),
        input_dynamics=scaled(base.input_dynamics), tuning=tuning,
        notes=base.notes + tuple(f"{k} multiplies {c} wherever the model uses it; its flags "
                                 f"{next(p.flag for p in params if p.name == k)} isolate a "
                                 f"change of {c} beyond its threshold"
                                 for c, k in walks.items()))


def truths_of(base: str) -> dict:
    """The ``TRUTHS`` of the model file ``base`` (empty for a shipped model): a variant's file
    declares its base's truth models."""
    from .variant import is_model_file
    if not is_model_file(base):
        return {}
    from .models import _import_file
    path = base.split(".py:")[0] + ".py" if ".py:" in base else base
    return dict(getattr(_import_file(Path(path)), "TRUTHS", {}) or {})


def variant_file_text(base: str, drifts: Mapping[str, float], why: str = "") -> str:
    """A model file that builds ``random_walk_variant(base, drifts)`` (``base`` a shipped name or
    an absolute model-file path)."""
    lines = [f'"""{base} with {", ".join(drifts)} estimated as random walks (nuisance parameters).',
             "",
             "Written by `ehafdd design --nuisance`" + (f": {why}" if why else "") + ".",
             "Any verb takes it as a model file (--model THIS_FILE.py).", '"""', "",
             "from modelgen.nuisance import random_walk_variant, truths_of", "",
             f"BASE = {base!r}",
             f"DRIFTS = {json.dumps({c: float(d) for c, d in drifts.items()})}", "", "",
             "def model():", "    return random_walk_variant(BASE, DRIFTS)", "", "",
             "TRUTHS = truths_of(BASE)", ""]
    return "\n".join(lines)


__all__ = ["random_walk_variant", "truths_of", "variant_file_text"]
