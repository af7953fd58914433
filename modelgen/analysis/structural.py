"""Structural identifiability: the map from physical parameters to the model's coefficients
(A21, A32, ...), and which physical parameters can be recovered from the coefficients alone and
which only in combination.
"""

from __future__ import annotations

import itertools
import math
from typing import Mapping

import casadi as ca
import numpy as np

from ..spec import ModelSpec, Symbols


def model_coefficients(spec: ModelSpec) -> list[dict]:
    """The coefficients of the model's linear(ised) state equations as functions of its parameters.

    A coefficient is a non-zero entry of ``d xdot_i / d (states, input states, inputs)`` at rest
    (every state, input state and input zero; parameters free), in SI: ``A{i}{j}`` for a state
    column and ``B{i}{j}`` for an input-side column (input states, then inputs), 1-based as in
    the paper (A21 = -Ksd / (m lT^2), A32 = -4 beta A / Vo, B31 = 4 beta C1g / Vo, ...).

    Returns
    -------
    list of dict
        ``name``, ``row`` (state), ``column``, ``value`` (at nominal), ``exponents``
        (``{parameter: power}`` when the coefficient is a monomial of the parameters, else None),
        ``factor`` (the numeric factor of the monomial), ``expression`` (CasADi's text).
    """
    par_names = [q.name for q in spec.parameters] + [c.name for c in spec.constants]
    pv = {q.name: spec.constant(q.nominal).value for q in spec.parameters}
    pv.update(spec.constant_values())
    syms = {name: ca.SX.sym(name) for name in par_names}
    xs = [ca.SX.sym(q.name) for q in spec.states]
    ws = [ca.SX.sym(q.name) for q in spec.input_states]
    us = [ca.SX.sym(q.name) for q in spec.inputs]
    table = dict(syms)
    table.update({q.name: s for q, s in zip(spec.states, xs)})
    table.update({q.name: s for q, s in zip(spec.input_states, ws)})
    table.update({q.name: s for q, s in zip(spec.inputs, us)})
    dyn = spec.dynamics(Symbols(table))
    cols = xs + ws + us
    col_names = [q.name for q in spec.states] + [q.name for q in spec.input_states] + \
        [q.name for q in spec.inputs]
    psym = ca.vertcat(*[syms[n] for n in par_names])
    v_nom = np.array([pv[n] for n in par_names])
    rng = np.random.default_rng(12345)
    out = []
    for i, q in enumerate(spec.states):
        expr = ca.SX(dyn[q.name])
        for j, c in enumerate(cols):
            d = ca.jacobian(expr, c)
            d = ca.substitute(d, ca.vertcat(*cols), ca.DM.zeros(len(cols)))
            f = ca.Function("c", [psym], [d])
            val = float(f(v_nom))
            if val == 0.0 or not math.isfinite(val):
                continue
            kind = "A" if j < len(xs) else "B"
            jj = j + 1 if j < len(xs) else j - len(xs) + 1
            # a monomial c = k prod p^e  <=>  d log|c| / d log p constant and integer
            g = ca.Function("g", [psym], [ca.jacobian(d, psym) * psym.T / d])
            e1 = np.asarray(g(v_nom)).ravel()
            e2 = np.asarray(g(v_nom * rng.uniform(0.5, 2.0, v_nom.shape))).ravel()
            exps = None
            factor = None
            if np.allclose(e1, e2, atol=1e-9) and np.allclose(e1, np.round(e1), atol=1e-9):
                exps = {n: int(round(x)) for n, x in zip(par_names, e1) if round(x) != 0}
                factor = val / math.prod(pv[n] ** k for n, k in exps.items())
            out.append({"name": f"{kind}{i + 1}{jj}", "row": q.name, "column": col_names[j],
                        "value": val, "exponents": exps, "factor": factor,
                        "expression": str(d)})
    return out


def _format_monomial(exps: Mapping[str, int], factor: float | None) -> str:
    num = [n if k == 1 else f"{n}^{k}" for n, k in exps.items() if k > 0]
    den = [n if k == -1 else f"{n}^{-k}" for n, k in exps.items() if k < 0]
    f = "" if factor is None else (f"{factor:g}" if abs(abs(factor) - 1) > 1e-12 else
                                   ("-" if factor < 0 else ""))
    top = " ".join(num) or "1"
    s = f"{f} {top}".strip() if f not in ("", "-") else f"{f}{top}"
    return s + (" / (" + " ".join(den) + ")" if len(den) > 1 else (" / " + den[0] if den else ""))


def physical_parameters(spec: ModelSpec, max_known: int = 2) -> dict:
    """Which physical parameters the model's coefficients determine, alone or in combination.

    Works on ``log |c| = log |k| + M log p`` (every coefficient a monomial ``k prod p^e``; a
    non-monomial coefficient is reported and left out of the algebra).  Parameter ``p_i`` is
    recoverable from the coefficients iff ``e_i`` lies in the row space of ``M``; the null space
    of ``M`` lists the scalings of parameters that leave every coefficient unchanged (only
    combinations invariant to them can be recovered: the indirect approach, Isermann).

    Parameters
    ----------
    max_known : int
        Size up to which minimal sets of *known* parameters are listed that make each augmented
        parameter recoverable.

    Returns
    -------
    dict
        ``coefficients`` (see :func:`model_coefficients`, with ``formula``), ``parameters``
        involved, ``rank``, ``recoverable_alone``, ``only_in_combination``, ``not_involved``,
        ``invariant_scalings`` (list of ``{parameter: power}``), and ``augmented``: per augmented
        parameter the coefficients that carry it and the minimal known sets.
    """
    coefs = model_coefficients(spec)
    mono = [c for c in coefs if c["exponents"] is not None]
    names = sorted({n for c in mono for n in c["exponents"]},
                   key=lambda n: ([q.name for q in spec.parameters] +
                                  [c.name for c in spec.constants]).index(n))
    for c in coefs:
        c["formula"] = (_format_monomial(c["exponents"], c["factor"]) if c["exponents"] is not None
                        else c["expression"])
    nominals = {q.nominal for q in spec.parameters}
    all_names = [q.name for q in spec.parameters] + [c.name for c in spec.constants
                                                     if c.name not in nominals]
    not_involved = [n for n in all_names if n not in names]
    M = np.array([[c["exponents"].get(n, 0) for n in names] for c in mono], dtype=float)
    if M.size == 0:
        M = np.zeros((0, len(names)))
    rank = int(np.linalg.matrix_rank(M)) if M.size else 0

    def in_rowspace(rows: np.ndarray, vec: np.ndarray) -> bool:
        if rows.size == 0:
            return False
        return np.linalg.matrix_rank(np.vstack([rows, vec])) == np.linalg.matrix_rank(rows)

    eye = np.eye(len(names))
    alone = [n for i, n in enumerate(names) if in_rowspace(M, eye[i])]
    combo = [n for n in names if n not in alone]
    # integer basis of the null space (exact, via SymPy) -- the invariant scalings
    import sympy
    scalings = []
    if M.size:
        for v in sympy.Matrix(M.astype(int).tolist()).nullspace():
            den = sympy.ilcm(*[sympy.fraction(x)[1] for x in v])
            vi = [int(x * den) for x in v]
            g = math.gcd(*vi) or 1
            vi = [x // g for x in vi]
            if next((x for x in vi if x != 0), 0) < 0:
                vi = [-x for x in vi]
            scalings.append({n: x for n, x in zip(names, vi) if x != 0})
    augmented = {}
    for q in spec.parameters:
        carriers = [c["name"] for c in mono if q.name in c["exponents"]]
        minimal: list[list[str]] = []
        if q.name in names:
            i = names.index(q.name)
            others = [n for n in names if n != q.name]
            for size in range(0, max_known + 1):
                for known in itertools.combinations(others, size):
                    if any(set(m) <= set(known) for m in minimal):
                        continue
                    rows = np.vstack([M] + [eye[names.index(k)] for k in known]) if known else M
                    if in_rowspace(rows, eye[i]):
                        minimal.append(list(known))
        augmented[q.name] = {"fault": q.fault, "coefficients": carriers,
                             "minimal_known_sets": minimal}
    return {"coefficients": coefs, "parameters": names, "rank": rank,
            "recoverable_alone": alone, "only_in_combination": combo,
            "not_involved": not_involved, "invariant_scalings": scalings,
            "augmented": augmented}
