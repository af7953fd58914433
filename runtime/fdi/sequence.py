"""Faults in sequence: the settled diagnoses of a flag history in order, when a second fault
follows the first.

The single-fault logic (:func:`runtime.fdi.diagnosis.isolate`) reads each signature on its own.
A second fault on top of a settled first one then often leaves no trace: after a flex-seal fault
(FS 111) a lost pressure transducer adds BM 101, and FS 111 / BM 101 still reads ``flex_seal``.
The rule here, evaluated causally along the history:

1. While no fault is established, a signature is read by the single-fault logic.
2. A fault is *established* once its candidate has settled (held for ``settle_s``), and stays
   *active* while every flag of its D-matrix row is up.
3. With active faults A, the flags their rows explain are X (the union of their rows).  A
   signature within X is A.  Flags outside X are isolated on their own: the unique fault B (not in
   A) whose row, restricted to the columns outside X, equals them; the candidate is then A + B.
4. When no single fault explains the flags outside X, the candidate is what the single-fault
   logic says of the whole signature (so this rule departs from it only where it positively
   isolates a second fault).
5. A candidate of several faults whose rows together raise exactly the flags another set of
   faults (as many or fewer) would raise is ``unknown``: the flags cannot say which set it is
   (eha: flex seal + bulk modulus and LVDT + pressure transducer both raise every flag).
6. While an estimator is dead (diverged, or warming up after a recovery) the candidate is the
   single-fault isolation on the live estimators (:func:`runtime.fdi.diagnosis.isolate_live`);
   ``unknown`` never clears the established faults.

What the D-matrix cannot tell apart this way is derived by :func:`overlap_table` (documented in
docs/failure-behaviour.md): a fault whose row lies inside the rows already active raises no new
flag and is invisible; two faults at once are read by the single-fault logic on their union.
"""

from __future__ import annotations

import numpy as np

from .diagnosis import NONE, UNKNOWN, DMatrix, isolate

JOIN = "+"


def label(faults) -> str:
    """The diagnosis text of a set of faults held at once, in the order they were established."""
    return JOIN.join(faults) if faults else NONE


def ambiguous(dm: DMatrix, faults) -> tuple[str, ...] | None:
    """Another set of faults, no larger than ``faults``, whose rows raise exactly the flags
    ``faults``' rows raise together; None when there is none (the set is isolable).

    Examples
    --------
    >>> from runtime.contract.loader import load_manifest
    >>> from runtime.fdi.diagnosis import dmatrix_from_manifest
    >>> dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    >>> ambiguous(dm, ("flex_seal", "bulk_modulus")), ambiguous(dm, ("flex_seal", "pressure"))
    (('lvdt', 'pressure'), None)
    """
    key = (dm.matrix.tobytes(), dm.matrix.shape, tuple(sorted(faults)))
    if key not in _AMBIGUOUS:
        _AMBIGUOUS[key] = _ambiguous(dm, tuple(faults))
    return _AMBIGUOUS[key]


_AMBIGUOUS: dict = {}


def _ambiguous(dm: DMatrix, faults: tuple[str, ...]) -> tuple[str, ...] | None:
    from itertools import combinations
    rows = dm.matrix.astype(bool)
    union = np.logical_or.reduce([rows[dm.faults.index(f)] for f in faults])
    mine = set(faults)
    for size in range(1, len(faults) + 1):
        for other in combinations(range(len(dm.faults)), size):
            names = tuple(dm.faults[i] for i in other)
            if set(names) != mine and np.array_equal(
                    np.logical_or.reduce([rows[i] for i in other]), union):
                return names
    return None


def candidate(dm: DMatrix, signature, active: tuple[str, ...],
              dead=None) -> tuple[str, tuple[str, ...]]:
    """The candidate of one signature given the faults established before it (and the dead
    estimators, ``dead`` (n_est,) bool, optional).

    Returns
    -------
    text : str
        ``none``, ``unknown``, a fault, or faults joined by ``+``.
    faults : tuple of str
        The faults it names (empty for ``none``/``unknown``).
    """
    sig = np.asarray(signature, dtype=bool)
    if dead is not None and np.any(dead):
        c = isolate(dm, sig, dead)
        return c, (() if c in (NONE, UNKNOWN) else (c,))
    if not sig.any():
        return NONE, ()
    rows = dm.matrix.astype(bool)
    held = tuple(f for f in active if sig[rows[dm.faults.index(f)]].all())
    if held:
        explained = np.logical_or.reduce([rows[dm.faults.index(f)] for f in held])
        new = sig & ~explained
        if not new.any():
            return label(held), held
        fits = [f for i, f in enumerate(dm.faults) if f not in held
                and (rows[i] & ~explained).any()
                and np.array_equal(rows[i] & ~explained, new)]
        if len(fits) == 1:
            both = held + (fits[0],)
            if ambiguous(dm, both) is not None:
                return UNKNOWN, ()
            return label(both), both
    c = isolate(dm, sig)
    return c, (() if c in (NONE, UNKNOWN) else (c,))


def sequence(dm: DMatrix, t: np.ndarray, flags: np.ndarray, n_settle: int,
             change: np.ndarray | None = None, memo: dict | None = None,
             dead: np.ndarray | None = None) -> dict:
    """The settled diagnoses of a flag history in order, by the rule of the module docstring.

    Parameters
    ----------
    dm : DMatrix
    t : (n_t,) ndarray
        Sample times, s.
    flags : (n_t, n_cols) bool ndarray
        Flags in D-matrix column order.
    n_settle : int
        Samples a candidate must hold to settle.
    change : (n_changes,) int ndarray, optional
        The rows at which the flags differ from the previous row (computed when not given).
    memo : dict, optional
        (signature, established faults, dead estimators) -> candidate, shared between calls
        with the same ``dm`` (the candidate is a function of those only).
    dead : (n_t, n_est) bool ndarray, optional
        Estimators that are not live at each row (``change`` must then hold their changes too).

    Returns
    -------
    dict
        ``timeline``: ``(t, candidate)`` at each change of the candidate; ``diagnoses``: one entry
        per fault as it was established (``fault``, ``start_s`` when its candidate began to hold,
        ``settled_at_s``, ``isolated_on``: ``signature`` or the faults whose unexplained flags
        isolated it, ``cleared_at_s`` when a settled candidate no longer named it, else None);
        ``diagnosis``: the candidate of the last settled stretch (what holds at the end), or the
        candidate at the last sample when nothing settled; ``holding``: its faults.
    """
    n_t = len(t)
    if n_t == 0:
        return {"timeline": [], "diagnoses": [], "diagnosis": NONE, "holding": []}
    if change is None:
        rows = flags if dead is None else np.hstack([flags, dead])
        change = np.flatnonzero(np.any(np.diff(rows.astype(np.int8), axis=0) != 0, axis=1)) + 1
    starts = np.concatenate([[0], change]).astype(int)
    timeline: list[tuple[float, str]] = []
    diagnoses: list[dict] = []
    state: tuple[str, ...] = ()           # faults of the last settled candidate
    run = None                            # [start index, text, faults, committed]
    last_settled = None

    def commit(r):
        nonlocal state, last_settled
        i0, text, faults, _ = r
        r[3] = True
        last_settled = (text, faults)
        if text == UNKNOWN:               # unexplained flags: the established faults stand
            return
        kept = [g for g in faults if g in state]
        for f in faults:
            if f not in state:
                on = kept if kept else "signature"
                diagnoses.append({"fault": f, "start_s": float(t[i0]),
                                  "settled_at_s": float(t[min(n_t - 1, i0 + n_settle - 1)]),
                                  "isolated_on": on, "cleared_at_s": None})
        for f in state:
            if f not in faults:
                for d in reversed(diagnoses):
                    if d["fault"] == f and d["cleared_at_s"] is None:
                        d["cleared_at_s"] = float(t[i0])
                        break
        state = tuple(faults)

    seen = {} if memo is None else memo   # (signature, established faults) -> candidate
    for i in starts:
        if run is not None and not run[3] and i - run[0] >= n_settle:
            commit(run)
        d = None if dead is None else dead[i]
        key = (flags[i].tobytes(), state, None if d is None or not d.any() else d.tobytes())
        hit = seen.get(key)
        if hit is None:
            hit = seen[key] = candidate(dm, flags[i], state, d)
        text, faults = hit
        if run is None or text != run[1]:
            run = [int(i), text, faults, False]
            timeline.append((float(t[i]), text))
    if not run[3] and n_t - run[0] >= n_settle:
        commit(run)
    if last_settled is None:
        last_settled = (run[1], run[2])
    return {"timeline": timeline, "diagnoses": diagnoses, "diagnosis": last_settled[0],
            "holding": list(last_settled[1])}


def overlap_table(dm: DMatrix) -> list[dict]:
    """What the D-matrix can say when two faults overlap, for every ordered pair (A, B).

    ``together``: the single-fault logic on the union of both rows (both faults at once);
    ``after``: the candidate of the union when A is established first (B follows A).
    """
    rows = dm.matrix.astype(bool)
    out = []
    for i, a in enumerate(dm.faults):
        for j, b in enumerate(dm.faults):
            if i == j:
                continue
            union = rows[i] | rows[j]
            out.append({"first": a, "then": b, "union": dm.format_row(union.astype(int)),
                        "together": isolate(dm, union),
                        "after": candidate(dm, union, (a,))[0],
                        "new_flags": dm.format_row((rows[j] & ~rows[i]).astype(int))})
    return out


def overlap_markdown(dm: DMatrix) -> str:
    """:func:`overlap_table` as the Markdown table of docs/failure-behaviour.md."""
    L = ["| first | then | union of the rows | flags the second adds | both at once | "
         "second after the first settled |", "|---|---|---|---|---|---|"]
    for r in overlap_table(dm):
        L.append(f"| {r['first']} | {r['then']} | {r['union']} | {r['new_flags']} | "
                 f"{r['together']} | {r['after']} |")
    return "\n".join(L) + "\n"
