"""The naming contract between an estimator model and the truth model its fault studies simulate.

The runtime pairs the two by name only: the bank's inputs and measurements are columns of the
truth's recording, a sensor fault's target is a truth sensor's ``target``, a process fault
schedules the truth parameter of the augmented parameter's name, starting from the truth's
``<name>_nom``.  A pair that disagrees generates without complaint and fails later, in a study, or
worse, runs and reads a fault where there is none.  :func:`check_pair` checks every field of the
:class:`~modelgen.truth.TruthSpec` the pairing reads, once, when the model is generated:

===============  ============================================================================
columns          every model measurement is a truth sensor column, in the same SI unit
sensors          ... measured by a sensor of the same name (``Measurement.sensor`` = ``target``)
inputs           every model input is a truth sensor column (a measured input, e.g. the coil
                 current) or the truth's ``reference`` (a known command); the truth's actuator
                 input ``input`` is read by one of its sensors
schedules        every scheduled truth parameter has its nominal ``<name>_nom`` among the truth's
                 constants; an augmented parameter of that name has the same unit and nominal
controller       the truth samples at the model's ``T`` (its controller is discrete at ``T``)
feedback         the fed-back column is one of the truth's sensor columns
===============  ============================================================================

An augmented parameter the truth does not schedule is allowed (its process fault cannot be
simulated, only diagnosed on a recording) and reported as a warning.
"""

from __future__ import annotations

import math

import casadi as ca

from .errors import ModelSpecError
from .spec import ModelSpec
from .truth import TruthSpec, n_p, _symbols


def _close(a: float, b: float) -> bool:
    return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)


def check_pair(spec: ModelSpec, truth: TruthSpec) -> list[str]:
    """Check the naming contract of ``spec`` and its truth ``truth``.

    Parameters
    ----------
    spec : ModelSpec
        The estimator model (``spec.truth`` names ``truth``).
    truth : TruthSpec
        The truth model its fault studies simulate.

    Returns
    -------
    list of str
        Warnings: what the pair allows but a user may not expect (an augmented parameter the
        truth does not schedule).

    Raises
    ------
    ModelSpecError
        The first mismatch, naming the model's field, the truth's field and the fix.
    """
    m, t = spec.name, truth.name
    cols = {s.column: s for s in truth.sensors}
    col_list = ", ".join(cols)
    if truth.feedback not in cols:            # TruthSpec checks it too; kept for a hand-built one
        raise ModelSpecError(f"{t}.feedback: {truth.feedback!r} is not one of its sensor columns "
                             f"({col_list}); feed back one of them")
    if not (math.isfinite(truth.T) and _close(truth.T, spec.T)):
        raise ModelSpecError(f"{t}.T: the truth's controller samples at {truth.T!r} s but model "
                             f"{m!r} at T = {spec.T!r} s; declare the same sample period in both")
    for q in spec.measurements:
        where = f"{m}.measurements.{q.name}"
        s = cols.get(q.name)
        if s is None:
            raise ModelSpecError(f"{where}: no sensor column {q.name!r} in truth {t!r} (its "
                                 f"columns: {col_list}); name the measurement like the truth's "
                                 f"column or add Sensor({q.name!r}, ...) to {t}.sensors")
        if q.sensor != s.target:
            raise ModelSpecError(f"{where}.sensor: {q.sensor!r}, but truth {t!r} names the sensor "
                                 f"of column {q.name!r} {s.target!r}; use the same name in both "
                                 "(a scenario's fault target is the truth's sensor name)")
        if q.unit != s.unit:
            raise ModelSpecError(f"{where}.unit: {q.unit!r}, but truth {t!r} records column "
                                 f"{q.name!r} in {s.unit!r}; both are SI: declare the same unit")
    _check_input_measured(truth, cols)
    for q in spec.inputs:
        where = f"{m}.inputs.{q.name}"
        if q.name == truth.reference.name:
            continue
        s = cols.get(q.name)
        if s is None:
            raise ModelSpecError(f"{where}: not a sensor column of truth {t!r} ({col_list}) nor "
                                 f"its reference {truth.reference.name!r}; name the input like "
                                 "the truth's sensor of it (or its reference), or add the sensor")
        sensor = getattr(q, "sensor", "")
        if sensor and sensor != s.target:
            raise ModelSpecError(f"{where}.sensor: {sensor!r}, but truth {t!r} names the sensor of "
                                 f"column {q.name!r} {s.target!r}; use the same name in both")
        if q.unit != s.unit:
            raise ModelSpecError(f"{where}.unit: {q.unit!r}, but truth {t!r} records column "
                                 f"{q.name!r} in {s.unit!r}; declare the same SI unit")
    tconst = {c.name: c for c in truth.constants}
    sched = {q.name: q for q in truth.scheduled}
    for q in truth.scheduled:
        if f"{q.name}_nom" not in tconst:
            raise ModelSpecError(f"{t}.scheduled.{q.name}: no constant {q.name}_nom in "
                                 f"{t}.constants; a schedule starts from the nominal: add "
                                 f"Constant({q.name + '_nom'!r}, ...)")
    warnings = []
    for p in spec.parameters:
        where = f"{m}.parameters.{p.name}"
        q = sched.get(p.name)
        if q is None:
            warnings.append(f"{where}: truth {t!r} does not schedule {p.name!r} (its scheduled "
                            f"parameters: {', '.join(sched) or 'none'}): a {p.fault!r} fault "
                            "cannot be simulated, only diagnosed on a recording")
            continue
        if p.unit != q.unit:
            raise ModelSpecError(f"{where}.unit: {p.unit!r}, but truth {t!r} schedules "
                                 f"{p.name!r} in {q.unit!r}; declare the same SI unit")
        mine = spec.constant(p.nominal).value
        theirs = tconst[f"{p.name}_nom"].value
        if not _close(mine, theirs):
            raise ModelSpecError(f"{where}.nominal: {p.nominal} = {mine!r} {p.unit}, but truth "
                                 f"{t!r} starts {p.name!r} from {p.name}_nom = {theirs!r}; the "
                                 "bank would read a fault in a healthy plant: use one value")
    return warnings


def _check_input_measured(truth: TruthSpec, cols: dict) -> None:
    """The truth's actuator input is read by one of its sensors (the recording's input column)."""
    xs = ca.SX.sym("xs", len(truth.states))
    u = ca.SX.sym("u")
    theta = ca.SX.sym("theta", len(truth.scheduled))
    p = ca.SX.sym("p", n_p(truth))
    try:
        readings = truth.sensors_fn(_symbols(truth, xs, u, theta, p))
    except ModelSpecError:
        raise
    except Exception as exc:  # the user's code: report it as a model error, not a traceback
        raise ModelSpecError(f"{truth.name}.sensors_fn raised {type(exc).__name__}: {exc}") from None
    missing = [c for c in cols if c not in readings]
    if missing:
        raise ModelSpecError(f"{truth.name}.sensors_fn: no expression for column(s) "
                             f"{', '.join(missing)}; return one per sensor column")
    if not any(ca.depends_on(ca.SX(readings[c]), u) for c in cols):
        raise ModelSpecError(f"{truth.name}.controller: its output {truth.input.name!r} is read by "
                             "no sensor; add a sensor whose expression is s."
                             f"{truth.input.name} (the recording's input column)")
