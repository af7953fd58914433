"""A first tuning of a bank from its observability report and the fault magnitudes to detect.

Pure: takes the report of :func:`modelgen.analysis.observability.observability_report` (the
CRLB of every parameter from every estimator, over the analysis window and over the filter's
short windows) and the smallest relative change of each parameter the bank should detect, and
returns a bank configuration (the structure of a configuration file) with the reasons.  The
rules (docs/changing-the-model.md, "A first tuning"):

* **Threshold** of a parameter: half the smallest fault to detect (``m / 2``: midway between the
  healthy and the faulty value), raised to ``FALSE_ALARM_K`` times the largest run-window CRLB
  of the estimators that follow it (the noise of a fault-free estimate stays below it); a
  threshold above ``0.8 m`` means the data cannot resolve that fault: reported.
* **Quiet** estimators of a parameter: those whose short-window CRLB exceeds half the
  threshold -- a fault twice the threshold does not lift their estimate above it, two standard
  deviations clear, within one settling time; so its process fault
  raises that parameter's flags in the other estimators only (``residuals.quiet``; see
  :func:`runtime.fdi.diagnosis.quiet`).  Quiet sets that would leave two faults with one row
  are reduced, weakest first, until every fault is isolable.
* **Random-walk rate** of a parameter (scaled, per sqrt(s)): ``m / sqrt(FOLLOW_S)`` (the walk's
  spread reaches the fault in ``FOLLOW_S``); a tenth of it in a quiet estimator, whose estimate
  is otherwise noise-driven.  The physical states walk at ``STATE_RATE`` (scaled, per sqrt(s)), the measurement noise is
  the sensors' declared noise.
* **Settling** is the report's short window (the time over which the CRLB was judged);
  persistence and clearing 0.4 of it; the warm-up one short window.
"""

from __future__ import annotations

import math
from itertools import combinations

from ..errors import ModelSpecError
from ..spec import ModelSpec
from .isolability import fault_signature_matrix

FALSE_ALARM_K = 4.0       # threshold >= this x the run-window CRLB of a following estimator
FOLLOW_S = 2.0            # the random walk's spread reaches the fault magnitude in this time
QUIET_RATE = 0.1          # random-walk rate of a quiet estimator, relative
DEFAULT_MAGNITUDE = 0.5   # smallest relative change to detect when none is given
FOLLOW_MARGIN = 0.5       # an estimator follows when its short-window CRLB <= this x threshold
STATE_RATE = 0.01         # random-walk rate of every scaled physical state, per sqrt(s)


def _isolable(rows: dict) -> bool:
    vals = list(rows.values())
    return all(any(r) for r in vals) and all(a != b for a, b in combinations(vals, 2))


def first_tuning(spec: ModelSpec, report: dict, magnitudes: dict[str, float] | None = None
                 ) -> tuple[dict, list[str]]:
    """The bank configuration of a first tuning, and the reasons (one line each).

    Parameters
    ----------
    spec : ModelSpec
    report : dict
        The observability report of ``spec`` (``estimators.<E>.crlb_rel_std`` and
        ``crlb_rel_std_short_window`` by fault, ``short_window_s``).
    magnitudes : dict, optional
        Fault name (or parameter name) -> smallest relative change to detect (0.6: 1.6 x
        nominal); default :data:`DEFAULT_MAGNITUDE` for each.

    Returns
    -------
    config : dict
        ``{"filter": {...}, "residuals": {...}}``, a bank configuration file's structure.
    reasons : list of str

    Raises
    ------
    ModelSpecError
        A magnitude names no fault or parameter of the model, or is not positive.
    """
    magnitudes = dict(magnitudes or {})
    names = {q.fault: q for q in spec.parameters} | {q.name: q for q in spec.parameters}
    for k, v in magnitudes.items():
        if k not in names:
            raise ModelSpecError(f"{k!r} is not a fault or parameter of {spec.name}; "
                                 f"expected some of {', '.join(q.fault for q in spec.parameters)}",
                                 field="fault")
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ModelSpecError(f"{k}={v!r}: expected a positive relative change "
                                 "(0.6: the parameter 1.6 x nominal)", field="fault")
    est = report["estimators"]
    bank = [e.name for e in spec.bank]
    reasons = []
    thr, quiet, q_rate, e_rates = {}, {}, {}, {e: {} for e in bank}
    for q in spec.parameters:
        m = float(magnitudes.get(q.fault, magnitudes.get(q.name, DEFAULT_MAGNITUDE)))
        run = {e: float(est[e]["crlb_rel_std"][q.fault]) for e in bank}
        short = {e: float(est[e]["crlb_rel_std_short_window"][q.fault]) for e in bank}
        t = m / 2
        follow = [e for e in bank if short[e] <= FOLLOW_MARGIN * t] or [min(bank, key=short.get)]
        floor = FALSE_ALARM_K * max(run[e] for e in follow)
        if floor > t:
            reasons.append(f"{q.name}: threshold raised from {t:.3g} to {floor:.3g} "
                           f"({FALSE_ALARM_K:g} x the CRLB {max(run[e] for e in follow):.3g} of "
                           f"{', '.join(follow)}) so that a healthy run stays below it")
            t = floor
        if t > 0.8 * m:
            reasons.append(f"{q.fault}: a change of {m:.3g} is below what the data resolve "
                           f"(threshold {t:.3g}); detect larger faults or excite more")
        thr[q.name] = round(t, 4)
        quiet[q.name] = [e for e in bank if e not in follow]
        q_rate[q.name] = round(m / math.sqrt(FOLLOW_S), 4)
        for e in quiet[q.name]:
            reasons.append(f"{q.name}: {e} is quiet (CRLB over {report['short_window_s'] * 1e3:.0f}"
                           f" ms {short[e]:.3g} > {FOLLOW_MARGIN:g} x threshold {t:.3g}): a {q.fault} fault raises "
                           f"{q.flag} in {', '.join(follow)} first")
            e_rates[e][q.name] = round(q_rate[q.name] * QUIET_RATE, 4)
    # quiet sets that merge two rows are reduced, the estimator with the smallest CRLB first
    sig = fault_signature_matrix(spec)

    def rows():
        out = {}
        for f, kind, r in zip(sig.faults, sig.kinds, sig.matrix):
            if kind == "process":
                q = next(p for p in spec.parameters if p.fault == f)
                r = tuple(v if not (p == q.name and e in quiet[q.name]) else 0
                          for v, p, e in zip(r, sig.flag_parameter, sig.flag_estimator))
            out[f] = r
        return out
    while not _isolable(rows()):
        cands = [(float(est[e]["crlb_rel_std_short_window"][q.fault]), q.name, e)
                 for q in spec.parameters for e in quiet[q.name]]
        if not cands:
            break
        _, p, e = min(cands)
        quiet[p].remove(e)
        e_rates[e].pop(p, None)
        reasons.append(f"{p}: {e} kept as a follower (quiet, it would leave two faults with one "
                       "D-matrix row)")
    # the physical states: a small random walk for what the model leaves out (O(1) scaled
    # states), the initial spread of a state known to a tenth of its scale
    filt = {"q_rate": {x.name: STATE_RATE for x in spec.states} | q_rate,
            "p0_std": {x.name: 0.1 for x in spec.states}
            | {q.name: q_rate[q.name] for q in spec.parameters}}
    for e in bank:
        if e_rates[e]:
            filt[e] = {"q_rate": e_rates[e]}
    settle = float(report["short_window_s"])
    res = {"threshold": thr, "persistence_s": round(0.4 * settle, 6),
           "clear_s": round(0.4 * settle, 6), "settle_s": settle,
           "warmup_s": settle}
    qt = {p: v for p, v in quiet.items() if v}
    if qt:
        res["quiet"] = qt
    return {"filter": filt, "residuals": res}, reasons
