"""Robustness of the bank to errors in the model's constants: sensitivity and tolerance.

The question a user of a real actuator asks first: how wrong may a constant of the model be
before a fault-free actuator raises a flag?  For every estimator, augmented parameter and constant
this module gives

* the **sensitivity** ``S = d(theta_hat / theta_nominal) / d(c_model / c_true)``: how much the
  estimate of the augmented parameter moves, relative to nominal, per relative error of the
  constant in the *model* (the plant keeps its true value; a plant that differs by ``-d`` is the
  same to first order), averaged over the report's window;
* the **tolerance** ``(threshold - |b0|) / |S|``: the relative constant error that moves the
  estimate to its residual threshold from where the fault-free estimate already is (``b0``, its
  relative bias on the nominal plant over the window: the margin the model's other differences
  leave); ``inf`` when the estimate does not move.

Method: the first-order bias of the misspecified EKF itself, from the output and state
sensitivities of the model.  A constant error ``d`` makes the filter's model predict the state and
the outputs wrongly by ``F^c c d`` and ``H^c c d`` (CasADi's exact Jacobians of the discrete model,
propagated through the known input dynamics); the filter's gains ``K_k`` (from its own Riccati
recursion with the bank's ``P0``, ``Q``, ``R``, linearised along its nominal estimates) turn those
prediction errors into an estimation error -- :func:`linearised_ekf_bias`.  Why not the
asymptotic least-squares bias of an output-error fit over the window: the EKF forgets old data
through its random walks, and where a parameter is weakly seen (beta from the pressure alone) the
least-squares bias (130x for A in E3) is far from what the filter does (6.5x); the linearised
filter agrees with the nonlinear bank to a few percent (tests/codegen/test_robustness.py checks it
against simulation).  Exact structural cases follow from the model: where a constant enters only in
a product with a parameter (``Ksd / lT^2``, ``beta / Vo``), the parameter absorbs the error
exactly (``S = 2`` for lT on Ksd, ``S ~ 1`` for Vo on beta).
"""

from __future__ import annotations

import math
from typing import Sequence

import casadi as ca
import numpy as np

from ..derive import symbolic
from ..errors import ModelSpecError
from ..spec import ModelSpec
from . import identifiability as idf


def default_constants(spec: ModelSpec) -> list[str]:
    """The constants the report covers: those the spec declares calibratable, else every constant
    that is not an augmented parameter's nominal value; a constant whose value is zero (the
    Coulomb friction of a model that neglects it) has no relative error and is left out."""
    declared = [c.name for c in spec.constants if c.calibrate is not None]
    nominals = {q.nominal for q in spec.parameters}
    names = declared or [c.name for c in spec.constants if c.name not in nominals]
    values = spec.constant_values()
    return [c for c in names if values[c] != 0]


def _functions(spec: ModelSpec) -> ca.Function:
    dm = symbolic.discrete_model(spec, scaled=True)
    jw = ca.densify(ca.jacobian(dm.f, dm.w)) if dm.w.numel() else ca.SX(spec.n_x, 0)
    jp = ca.densify(ca.jacobian(dm.f, dm.p))
    gw = ca.densify(ca.jacobian(dm.w_next, dm.w)) if dm.w.numel() else ca.SX(0, 0)
    gp = ca.densify(ca.jacobian(dm.w_next, dm.p)) if dm.w.numel() else ca.SX(0, dm.p.numel())
    hp = ca.densify(ca.jacobian(dm.h, dm.p))
    return ca.Function("sensitivity_jacobians", [dm.z, dm.w, dm.u, dm.p],
                       [dm.F, jw, jp, gw, gp, dm.H, hp])


def _error_step(spec: ModelSpec, est, n_c: int) -> ca.Function:
    """One sample of the linearised EKF and its error propagation, as a CasADi function.

    Accumulated: ``P`` (n_x, n_x), the error ``E`` (n_x, n_c), the input-state error ``Rw``
    (n_w, n_c), the weighted sum of ``E`` (``acc``).  Per sample: the estimates ``z_k``,
    ``z_{k+1}``, the input state ``w_k``, the input ``u_k``, the window weight ``wt``.
    """
    n_x, n_w, n_u = spec.n_x, len(spec.input_states), len(spec.inputs)
    n_p = len(spec.constants)
    J = _functions(spec)
    P, E = ca.SX.sym("P", n_x, n_x), ca.SX.sym("E", n_x, n_c)
    Rw, acc = ca.SX.sym("Rw", n_w, n_c), ca.SX.sym("acc", n_x, n_c)
    zk, zk1 = ca.SX.sym("zk", n_x), ca.SX.sym("zk1", n_x)
    wk, uk = ca.SX.sym("wk", n_w), ca.SX.sym("uk", n_u)
    wt = ca.SX.sym("wt")
    p = ca.SX.sym("p", n_p)
    sel = ca.SX.sym("sel", n_p, n_c)          # d p / d(relative change of each constant)
    q, r = ca.SX.sym("q", n_x), ca.SX.sym("r", len(est.measurements))
    F, Fw, Fp, Gw, Gp, _, _ = J(zk, wk, uk, p)
    _, _, _, _, _, H, Hp = J(zk1, wk, uk, p)
    rows = symbolic.measurement_indices(spec, est)
    Hk, Hpk = H[rows, :], Hp[rows, :] @ sel
    Pm = F @ P @ F.T + ca.diag(q)
    Em = F @ E + (Fw @ Rw if n_w else 0) + Fp @ sel
    Rw_next = Gw @ Rw + Gp @ sel if n_w else Rw
    S = Hk @ Pm @ Hk.T + ca.diag(r)
    K = ca.solve(S, Hk @ Pm).T
    E_next = Em - K @ (Hk @ Em + Hpk)
    IKH = ca.DM.eye(n_x) - K @ Hk
    P_next = IKH @ Pm @ IKH.T + K @ ca.diag(r) @ K.T
    P_next = 0.5 * (P_next + P_next.T)
    return ca.Function("ekf_error_step", [P, E, Rw, acc, zk, zk1, wk, uk, wt, p, sel, q, r],
                       [P_next, E_next, Rw_next, acc + wt * E_next])


def _last(out, chunk: int, n_x: int, n_c: int, n_w: int):
    """The accumulated values after the last sample of a ``mapaccum`` chunk (horzcat'ed)."""
    P, E, Rw, acc = (np.asarray(v) for v in out)
    return (P[:, -n_x:], E[:, -n_c:], Rw[:, -n_c:] if n_w else np.zeros((0, n_c)),
            acc[:, -n_c:])


def linearised_ekf_bias(spec: ModelSpec, traj: idf.Trajectory, tuning: idf.FilterTuning,
                        k0: int, n: int, constants: Sequence[str]) -> dict[str, np.ndarray]:
    """First-order error of every estimator's EKF per relative constant error, averaged over the
    window ``[k0, k0 + n)``: ``{estimator: (n_x, n_c)}`` in the scaled coordinates; and under
    ``(estimator, "nominal")`` the nominal estimate's window mean (n_x,), scaled.

    The EKF is linearised along its own nominal estimates (run on ``traj``'s noise-free data: the
    filter's operating point, which differs from the plant's where the model does); its gains
    ``K_k`` follow from the Riccati recursion with the bank's tuning (``P0``, ``Q``, ``R``), and the
    error ``e = z_hat - z_hat_nominal`` of an EKF whose model has the constant ``c (1 + d)`` obeys,
    to first order in ``d``,

        e-_{k+1} = F_k e_k + F^w_k r_k + F^c_k c,     r_{k+1} = G^w_k r_k + G^c_k c,
        e_{k+1}  = e-_{k+1} - K_{k+1} (H_{k+1} e-_{k+1} + H^c_{k+1} c)

    (``r`` the error of the known input states).  The recursion runs as one CasADi ``mapaccum``.
    """
    names = [c.name for c in spec.constants]
    cols = [names.index(c) for c in constants]
    p = idf.constant_vector(spec)
    n_end = k0 + n
    sel = np.zeros((len(p), len(cols)))
    for j, c in enumerate(cols):
        sel[c, j] = p[c]
    w = traj.w[:n_end] if traj.w.size else np.zeros((n_end, 0))
    weight = np.zeros(n_end - 1)
    weight[max(0, k0 - 1):] = 1.0 / n                  # E_{k+1} for k + 1 in the window
    result = {}
    chunk = 1000                                       # mapaccum is built once per chunk length
    n_steps = n_end - 1
    n_pad = -(-n_steps // chunk) * chunk
    for e_i, est in enumerate(spec.bank):
        z_hat = idf.ekf_filter(spec, tuning, est, traj.u[:n_end], traj.y[:n_end])["z"]
        step = _error_step(spec, est, len(cols)).mapaccum("ekf_error_run", chunk, 4, {})
        rows = symbolic.measurement_indices(spec, est)
        r = (tuning.r_std[e_i][rows] / np.array([spec.measurements[j].scale for j in rows])) ** 2
        pad = n_pad - n_steps                          # weight 0 after the end: no effect on acc
        zk = np.vstack([z_hat[:-1], np.repeat(z_hat[-2:-1], pad, axis=0)]).T
        zk1 = np.vstack([z_hat[1:], np.repeat(z_hat[-1:], pad, axis=0)]).T
        wk = np.vstack([w[:-1], np.repeat(w[-2:-1], pad, axis=0)]).T if w.shape[1] else \
            np.zeros((0, n_pad))
        uk = np.vstack([traj.u[:n_steps], np.repeat(traj.u[n_steps - 1:n_steps], pad, axis=0)]).T
        wt = np.concatenate([weight, np.zeros(pad)])
        P = np.diag(tuning.p0[e_i])
        E = np.zeros((spec.n_x, len(cols)))
        Rw = np.zeros((w.shape[1], len(cols)))
        acc = np.zeros((spec.n_x, len(cols)))
        for a in range(0, n_pad, chunk):
            b = a + chunk
            P, E, Rw, acc = _last(step(P, E, Rw, acc, zk[:, a:b], zk1[:, a:b], wk[:, a:b],
                                       uk[:, a:b], wt[a:b], p, sel, tuning.q[e_i], r),
                                  chunk, spec.n_x, len(cols), w.shape[1])
        result[est.name] = acc
        result[(est.name, "nominal")] = z_hat[k0:n_end].mean(axis=0)
    return result


def window_deviation(spec: ModelSpec, traj: idf.Trajectory, tuning: idf.FilterTuning, k0: int,
                     n: int, constant: str, rel_error: float) -> dict:
    """The nonlinear filters' estimates with the model's ``constant`` wrong by ``rel_error``:
    ``{estimator: {fault: window mean of estimate / nominal - 1}}`` (noise-free data of ``traj``).
    """
    names = [c.name for c in spec.constants]
    p = idf.constant_vector(spec)
    p[names.index(constant)] *= 1.0 + rel_error
    values = spec.constant_values()
    out = {}
    for est in spec.bank:
        z = idf.ekf_filter(spec, tuning, est, traj.u[:k0 + n], traj.y[:k0 + n], p=p)["z"]
        mean = z[k0:k0 + n].mean(axis=0)
        out[est.name] = {q.fault: float(mean[spec.n_x - len(spec.parameters) + i] * q.scale
                                        / values[q.nominal] - 1.0)
                         for i, q in enumerate(spec.parameters)}
    return out


def nonlinear_tolerance(spec: ModelSpec, traj: idf.Trajectory, tuning: idf.FilterTuning, k0: int,
                        n: int, constant: str, first_order: float, steps: int = 3) -> dict:
    """The constant error (either sign) at which the first estimate of the bank reaches its
    threshold, with the nonlinear filters: bisection on ``[0, first_order]`` when the first-order
    tolerance already crosses a threshold, else the first-order value is confirmed (``exact``
    False) or found too cautious up to 2x.

    Returns ``{"tolerance", "estimator", "fault", "deviation_at_first_order", "method"}``.
    """
    thr = {(e.name, q.fault): tuning.threshold_of(q.name, e.name)
           for e in spec.bank for q in spec.parameters}

    def worst(d):
        best = (0.0, None, None)
        for sign in (1.0, -1.0):
            dev = window_deviation(spec, traj, tuning, k0, n, constant, sign * d)
            for e, per in dev.items():
                for f, v in per.items():
                    ratio = abs(v) / thr[(e, f)]      # a flag that is off: 0
                    if ratio > best[0]:
                        best = (ratio, e, f)
        return best

    if not math.isfinite(first_order) or first_order <= 0:
        return {"tolerance": first_order, "estimator": None, "fault": None,
                "deviation_at_first_order": None, "method": "first-order (not checked)"}
    ratio, e, f = worst(first_order)
    result = {"deviation_at_first_order": ratio, "estimator": e, "fault": f}
    if ratio < 1.0:
        return {**result, "tolerance": first_order, "method": "first-order (nonlinear within)"}
    lo, hi = 0.0, first_order
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        r_mid, e_mid, f_mid = worst(mid)
        if r_mid >= 1.0:
            hi, e, f = mid, e_mid, f_mid
        else:
            lo = mid
    return {**result, "estimator": e, "fault": f, "tolerance": 0.5 * (lo + hi),
            "method": f"nonlinear (bisection, {steps} steps: within [{lo:.3g}, {hi:.3g}])"}


def robustness(spec: ModelSpec, traj: idf.Trajectory, tuning: idf.FilterTuning, k0: int,
               n: int, constants: Sequence[str] | None = None, nonlinear_check: int = 0) -> dict:
    """Sensitivity and tolerance of every estimator's augmented parameters to every constant.

    Parameters
    ----------
    traj : Trajectory
        The plant's (truth's) noise-free trajectory in the estimator's coordinates: the data the
        filters see (the report's nominal trajectory).
    tuning : FilterTuning
        The bank's tuning (gains) and thresholds (relative, per estimator:
        ``tuning.threshold_of``); a flag the configuration switches off has tolerance ``inf``.
    k0, n : int
        The window, in samples.
    constants : sequence of str, optional
        Default :func:`default_constants`.
    nonlinear_check : int
        For this many constants with the smallest first-order tolerance, check it with the
        nonlinear filters (:func:`nonlinear_tolerance`): a large error is seldom linear, and the
        first-order tolerance can be optimistic.

    Returns
    -------
    dict
        ``estimators.<E>.sensitivity.<constant>.<fault>`` and ``...tolerance...`` (relative, e.g.
        0.006 = 0.6 %), ``constants``, ``ranking`` (every (estimator, constant, fault) sorted by
        tolerance, smallest first) and ``weakest`` (the constant the bank can least afford to get
        wrong, with its tolerance).
    """
    names = list(constants) if constants is not None else default_constants(spec)
    known = [c.name for c in spec.constants]
    for c in names:
        if c not in known:
            raise ModelSpecError(f"robustness: {spec.name} has no constant {c!r}; expected one of "
                                 f"{', '.join(known)}")
    params = list(spec.parameters)
    values = spec.constant_values()
    bias = linearised_ekf_bias(spec, traj, tuning, k0, n, names)
    out = {}
    ranking = []
    for est in spec.bank:
        dz = bias[est.name]
        z0 = bias[(est.name, "nominal")]
        sens, tol, base = {}, {}, {}
        for q in params:
            i = spec.n_x - len(params) + params.index(q)
            base[q.fault] = float(z0[i] * q.scale / values[q.nominal] - 1.0)
        for j, c in enumerate(names):
            sens[c], tol[c] = {}, {}
            for q in params:
                i = spec.n_x - len(params) + params.index(q)
                S = float(dz[i, j] * q.scale / values[q.nominal])
                limit = tuning.threshold_of(q.name, est.name)
                margin = max(limit - abs(base[q.fault]), 0.0)
                # a flag the configuration switches off raises no false alarm: inf
                t = margin / abs(S) if S != 0 and math.isfinite(limit) else math.inf
                sens[c][q.fault] = S
                tol[c][q.fault] = t
                ranking.append({"estimator": est.name, "constant": c, "fault": q.fault,
                                "sensitivity": S, "tolerance": t,
                                "flag_off": not math.isfinite(limit)})
        out[est.name] = {"sensitivity": sens, "tolerance": tol, "nominal_bias": base}
    ranking.sort(key=lambda r: (r["tolerance"], r["estimator"], r["constant"], r["fault"]))
    per_constant = {}
    for r in ranking:
        per_constant.setdefault(r["constant"], {"first_order": r["tolerance"],
                                                "estimator": r["estimator"], "fault": r["fault"]})
    checked = {}
    for c in list(per_constant)[:max(0, nonlinear_check)]:
        checked[c] = nonlinear_tolerance(spec, traj, tuning, k0, n, c,
                                         per_constant[c]["first_order"])
        per_constant[c]["nonlinear"] = checked[c]
    for v in per_constant.values():
        v["tolerance"] = v["nonlinear"]["tolerance"] if "nonlinear" in v else v["first_order"]
    order = sorted(per_constant, key=lambda c: per_constant[c]["tolerance"])
    weakest_c = order[0] if order else None
    return {"constants": names, "window_s": [k0 * spec.T, (k0 + n) * spec.T],
            "thresholds": {e.name: {q.name: tuning.threshold_of(q.name, e.name)
                                    for q in params} for e in spec.bank},
            "estimators": out, "ranking": ranking,
            "per_constant": {c: per_constant[c] for c in order},
            "weakest": ({"constant": weakest_c, **per_constant[weakest_c]} if weakest_c else None)}


WARN_BELOW = 0.01       # the weakest tolerance is a warning below this (1 %)


def weakest_warning(robust: dict) -> str | None:
    """The warning the report gives when the weakest tolerance is below :data:`WARN_BELOW`
    (None otherwise): which flag or estimate reaches its threshold, for which error."""
    w = robust.get("weakest")
    if not w or not w["tolerance"] < WARN_BELOW:
        return None
    sim = w.get("simulated") or {}
    if "tolerance" in sim:
        what = (f"raises the {sim['flag']} flag" if sim.get("flag")
                else (sim.get("breaks") or "breaks the bank"))
        if w["tolerance"] > 0:
            return (f"a {100 * w['tolerance']:.2g} % error of {w['constant']} {what} on a "
                    "fault-free actuator (simulated, with the bank's configuration): calibrate "
                    f"{w['constant']} to better than that, or the bank raises false alarms")
        return ("the fault-free plant with every constant at its nominal already "
                + (f"raises the {sim['flag']} flag" if sim.get("flag")
                   else (sim.get("at_nominal_reason") or "breaks the bank"))
                + ": no error of any constant is tolerated; retune the bank (threshold, r_std) "
                "or change the model")
    nl = w.get("nonlinear") or {}
    lim = nl if nl.get("estimator") else w          # unchecked: the first-order ranking's
    if w["tolerance"] > 0:
        return (f"{lim['estimator']}'s {lim['fault']} estimate reaches its threshold for a "
                f"{100 * w['tolerance']:.2g} % error of {w['constant']}: calibrate "
                f"{w['constant']} to better than that, or the bank raises false alarms")
    return (f"{lim['estimator']}'s fault-free {lim['fault']} estimate is already at its threshold "
            f"with every constant at its nominal: no error of {w['constant']} (or of any "
            "constant) is tolerated; retune the bank (threshold, r_std) or change the model")


AGREE_FACTOR = 1.5     # a model-side tolerance agrees with the simulated one within this factor


def with_simulated(robust: dict, checked: dict) -> tuple[dict, list[str]]:
    """The report's robustness with each constant's tolerance checked by simulation.

    ``checked`` maps constants to what the runtime's check returned (``runtime.studies.
    tolerance.check_report``: the compiled bank with the configuration in use, fault-free noisy
    runs of the report's operating point whose plant differs in that constant, ``tolerance`` the
    smallest change at which a flag's persisted peak reaches its threshold; or ``skipped`` with
    the reason).  A checked constant's ``tolerance`` becomes the simulated one -- what a
    campaign sees -- and the model side's stays as ``model_side``; ``weakest`` and the order
    follow.  Returns the new section and the warnings: the weakest tolerance's
    (:func:`weakest_warning`, which replaces the model side's) and one per constant whose
    model-side figure is more than :data:`AGREE_FACTOR` away from the simulated one.
    """
    out = dict(robust)
    per = {c: dict(v) for c, v in robust.get("per_constant", {}).items()}
    warnings = []
    for c, sim in checked.items():
        if c not in per:
            continue
        per[c]["simulated"] = sim
        if "tolerance" not in sim:
            continue
        model_side = per[c]["tolerance"]
        per[c]["model_side"] = model_side
        per[c]["tolerance"] = sim["tolerance"]
        t = sim["tolerance"]
        if math.isfinite(t) and t > 0 and math.isfinite(model_side):
            ratio = model_side / t
        elif t == model_side:                 # both unbounded, or both zero
            ratio = 1.0
        else:
            ratio = math.inf if (t == 0 or not math.isfinite(model_side)) else 0.0
        per[c]["ratio_model_to_simulated"] = ratio
        agrees = 1.0 / AGREE_FACTOR <= ratio <= AGREE_FACTOR
        per[c]["agrees"] = agrees
        if not agrees:
            ms = "unbounded" if not math.isfinite(model_side) else f"{100 * model_side:.3g} %"
            st = "unbounded" if not math.isfinite(t) else f"{100 * t:.3g} %"
            where = (f" ({sim['flag']} rises first)" if sim.get("flag")
                     else f" ({sim['breaks']})" if sim.get("breaks") else "")
            warnings.append(f"{c}: the simulated tolerance is {st}{where}, the first-order figure "
                            f"{ms}; the report gives the simulated one, which is what a campaign "
                            "sees")
    order = sorted(per, key=lambda c: per[c]["tolerance"])
    out["per_constant"] = {c: per[c] for c in order}
    w = order[0] if order else None
    out["weakest"] = {"constant": w, **per[w]} if w else None
    out["simulated"] = {"checked": sorted(c for c in checked if "tolerance" in checked[c]),
                        "agree_factor": AGREE_FACTOR,
                        "disagree": [c for c in order if per[c].get("agrees") is False]}
    weakest = weakest_warning(out)
    return out, ([weakest] if weakest else []) + warnings


__all__ = ["AGREE_FACTOR", "default_constants", "linearised_ekf_bias", "robustness",
           "weakest_warning", "with_simulated"]
