"""The diagnosis matrix (D-matrix) as the manifest states it, and fault isolation.

The D-matrix is derived once, on the model side (``modelgen.analysis.isolability``), and written
into the manifest (``dmatrix``); this module reads it.  Columns are the flags: for each augmented
parameter, one flag per estimator (``<flag><k>``).  Rows are the faults: each sensor used by the
bank (kind ``sensor``), then each augmented parameter's process fault (kind ``process``).

* A sensor fault corrupts every estimator that uses the sensor: all flags of those estimators rise.
* A process fault is seen by every estimator: all flags of that parameter rise.

Isolation follows the paper's logic: a parameter fault when all flags of one parameter are up; a
sensor fault when the estimators that use that sensor are flagged and those that do not are clean.
Where several faults qualify, the one whose row equals the flags, else the one whose row holds
every raised flag (a single fault that explains them all), else ``unknown``.  The exact row
match is reported beside it.

Which parameter flagged is weighed too: a sensor's row raises every parameter flag of the
estimators that use it, a process row the flags of its one parameter.  A signature equal to a
process fault's row is that fault, even where a sensor matches it at estimator level (its
estimators flagged, some flags its own row raises down).  Where an estimator cannot follow a
parameter on the filter's time scale (a winding resistance seen through the current alone), the
bank configuration declares it quiet for that parameter (``residuals.quiet``, written by
``ehafdd tune`` from the CRLB report): the process row leaves it out and its flag may or may
not rise (:func:`quiet`).  A signature with every flag of that row up and no flag outside the
row and its quiet flags is the process fault, not the sensor whose estimators it flags.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..contract.manifest import as_manifest

NONE, UNKNOWN = "none", "unknown"


@dataclass(frozen=True)
class DMatrix:
    """``matrix[i, j]`` is 1 when fault ``faults[i]`` raises flag ``columns[j]``."""

    faults: tuple[str, ...]
    kinds: tuple[str, ...]                 # "sensor" or "process"
    estimators: tuple[str, ...]
    parameters: tuple[str, ...]            # augmented parameter (state) names
    flags: tuple[str, ...]                 # flag prefix per parameter
    matrix: np.ndarray                     # (n_faults, n_params * n_est), int
    uses: np.ndarray                       # (n_sensors, n_est) bool: estimator uses sensor
    active: np.ndarray | None = None       # (n_params * n_est,) bool: flags the bank raises
                                           # (None: all; see :func:`restrict`)
    touches: np.ndarray | None = None      # (n_faults, n_est) bool: the fault's derived row
                                           # raises a flag of that estimator (before restrict)
    may: np.ndarray | None = None          # (n_faults, n_flags) int: the flags the fault may
                                           # raise, its row and its quiet flags (None: its row)

    @property
    def columns(self) -> list[str]:
        """Column names in D-matrix order: each flag with its estimator's number (``FS1``, ``FS2``,
        ...)."""
        return [f"{f}{e + 1}" for f in self.flags for e in range(len(self.estimators))]

    def row(self, fault: str) -> np.ndarray:
        """The expected signature of ``fault``: its row of the matrix, (n_flags * n_est,)."""
        return self.matrix[self.faults.index(fault)]

    def signature_dict(self, row) -> dict[str, list[int]]:
        """A signature row as ``{flag: [bit per estimator]}`` (the form of ``result.json``)."""
        n = len(self.estimators)
        return {f: [int(v) for v in row[i * n:(i + 1) * n]] for i, f in enumerate(self.flags)}

    def format_row(self, row) -> str:
        """A signature row as text, e.g. ``FS 110 / BM 110``."""
        return " / ".join(f"{f} {''.join(str(int(v)) for v in bits)}"
                          for f, bits in self.signature_dict(row).items())

    def voiced(self) -> np.ndarray:
        """(n_est,) bool: estimators that raise at least one flag."""
        n_e = len(self.estimators)
        if self.active is None:
            return np.ones(n_e, dtype=bool)
        return self.active.reshape(len(self.parameters), n_e).any(axis=0)


def _check_isolable(faults, matrix: np.ndarray, change: str, fix_silent: str,
                    fix_same: str) -> None:
    """Refuse a reduced D-matrix that leaves a fault without a flag, or two faults with one row;
    ``change`` says what reduced it, the fixes what to do about each."""
    dead = [f for i, f in enumerate(faults) if not matrix[i].any()]
    if dead:
        raise ValueError(f"{change}, {', '.join(dead)} raises no flag: {fix_silent}")
    same = [(faults[i], faults[j]) for i in range(len(faults))
            for j in range(i + 1, len(faults)) if np.array_equal(matrix[i], matrix[j])]
    if same:
        raise ValueError(f"{change}, " + ", ".join(f"{a} and {b}" for a, b in same)
                         + f" raise the same flags: {fix_same}")


def restrict(dm: DMatrix, active) -> DMatrix:
    """The D-matrix of a bank configured to raise only the flags ``active`` (a threshold of
    ``inf`` switches a flag off): each row keeps the flags of the derived row that the bank
    still raises.  An estimator with no flag left cannot show a sensor fault, so the sensor rows
    ask only the estimators that still have a flag (:func:`isolate`).

    Raises ``ValueError`` naming the faults when the remaining flags no longer detect a fault
    or no longer tell two faults apart (the configuration is then not a diagnosis).
    """
    active = np.asarray(active, dtype=bool).reshape(-1)
    if active.shape != (dm.matrix.shape[1],):
        raise ValueError(f"active: expected {dm.matrix.shape[1]} flags, got {active.size}")
    if active.all():
        return dm
    matrix = dm.matrix * active[None, :]
    off = [c for c, a in zip(dm.columns, active) if not a]
    _check_isolable(dm.faults, matrix, f"with the flags {', '.join(off)} switched off",
                    "keep at least one of its flags", "keep a flag that tells them apart")
    may = None if dm.may is None else dm.may * active[None, :]
    return DMatrix(dm.faults, dm.kinds, dm.estimators, dm.parameters, dm.flags, matrix, dm.uses,
                   active.copy(), dm.touches, may)


def dmatrix_from_manifest(manifest: dict) -> DMatrix:
    """The D-matrix the manifest states (``dmatrix``), with which estimator uses which sensor.

    Examples
    --------
    >>> from runtime.contract.loader import load_manifest
    >>> dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    >>> dm.columns
    ['FS1', 'FS2', 'FS3', 'BM1', 'BM2', 'BM3']
    >>> dm.format_row(dm.row(dm.faults[0])), dm.kinds
    ('FS 110 / BM 110', ('sensor', 'sensor', 'process', 'process'))
    """
    manifest = as_manifest(manifest)
    d = manifest["dmatrix"]
    bank = manifest["bank"]
    params = manifest.parameters
    sensors = [f for f, k in zip(d["faults"], d["kinds"]) if k == "sensor"]
    uses = np.array([[s in e["sensors"] for e in bank] for s in sensors], dtype=bool).reshape(
        len(sensors), len(bank))
    matrix = np.array(d["matrix"], dtype=int).reshape(len(d["faults"]), -1)
    touches = matrix.reshape(len(d["faults"]), len(params), len(bank)).any(axis=1)
    return DMatrix(tuple(d["faults"]), tuple(d["kinds"]), tuple(e["name"] for e in bank),
                   tuple(p.name for p in params), tuple(p.flag for p in params),
                   matrix, uses, None, touches)


def isolate(dm: DMatrix, signature, dead=None) -> str:
    """Diagnose one signature (flags in D-matrix column order) by the paper's logic.

    ``dead`` (n_est,) bool, optional: estimators that are not live (diverged, or warming up
    after a recovery).  A dead estimator is no evidence either way: its columns are unknown, and
    the diagnosis rests on the live estimators' flags (:func:`isolate_live`).

    Returns a fault name, ``none`` (no flag) or ``unknown`` (no single fault explains it).
    """
    sig = np.asarray(signature, dtype=bool)
    if dm.active is not None:
        sig = sig & dm.active
    if dead is not None and np.any(dead):
        return isolate_live(dm, sig, dead)
    if not sig.any():
        return NONE
    n_e = len(dm.estimators)
    per_param = sig.reshape(len(dm.parameters), n_e)
    on = (np.ones_like(per_param) if dm.active is None
          else dm.active.reshape(len(dm.parameters), n_e))
    flagged_est = per_param.any(axis=0)
    voiced = dm.voiced()
    candidates = []
    rows = dm.matrix.astype(bool)
    exact = [f for i, f in enumerate(dm.faults) if np.array_equal(rows[i], sig)]
    if len(exact) == 1:
        return exact[0]               # its own row: also where a sensor matches by estimator
    if dm.may is not None:            # quiet estimators: a process fault whose row is up and
        may = dm.may.astype(bool)     # whose may-set holds every raised flag
        fits = [f for i, f in enumerate(dm.faults) if dm.kinds[i] == "process"
                and rows[i].any() and sig[rows[i]].all() and not (sig & ~may[i]).any()]
        if len(fits) == 1:
            return fits[0]
    for i, fault in enumerate(dm.faults):
        if dm.kinds[i] == "process":
            p = i - int(np.sum(np.array(dm.kinds) == "sensor"))
            if on[p].any() and rows[i].any() and sig[rows[i]].all():
                candidates.append(fault)
        else:
            users = dm.uses[i] & voiced
            if flagged_est[users].all() and not flagged_est[~users].any() and users.any():
                candidates.append(fault)
    if len(candidates) == 1:
        return candidates[0]
    return _explaining(dm.faults, rows, candidates, sig)


def quiet(dm: DMatrix, quiet_mask) -> DMatrix:
    """The D-matrix whose process rows leave out the flags of estimators that may stay quiet
    on that parameter's fault (``residuals.quiet`` of the bank configuration).

    ``quiet_mask`` (n_params * n_est,) bool in column order: estimator ``e`` cannot follow
    parameter ``p`` on the filter's time scale (its CRLB over a settle window is above the
    threshold, ``ehafdd tune``), so a weak fault of ``p`` raises ``p``'s flags in the other
    estimators only.  The flag stays on and still rises for a large fault; the sensor rows are
    unchanged.  A signature equal to such a row is that process fault, also where a sensor
    matches it at estimator level (:func:`isolate`).

    Raises ``ValueError`` when a process row is left empty or equal to another row.
    """
    q = np.asarray(quiet_mask, dtype=bool).reshape(-1)
    if q.shape != (dm.matrix.shape[1],):
        raise ValueError(f"quiet: expected {dm.matrix.shape[1]} flags, got {q.size}")
    if not q.any():
        return dm
    matrix = dm.matrix.copy()
    for i, kind in enumerate(dm.kinds):
        if kind == "process":
            matrix[i] = matrix[i] * ~q
    cols = [c for c, v in zip(dm.columns, q) if v]
    _check_isolable(dm.faults, matrix, f"with {', '.join(cols)} quiet",
                    "leave at least one estimator that follows its parameter",
                    "quiet fewer estimators")
    return DMatrix(dm.faults, dm.kinds, dm.estimators, dm.parameters, dm.flags, matrix, dm.uses,
                   dm.active, dm.touches, dm.matrix.copy())


def live_columns(dm: DMatrix, dead) -> np.ndarray:
    """(n_cols,) bool: the columns of the live estimators (column ``p * n_est + e``)."""
    dead = np.asarray(dead, dtype=bool)
    return ~np.tile(dead, len(dm.parameters))


def isolate_live(dm: DMatrix, signature, dead) -> str:
    """Isolation with dead estimators: the D-matrix restricted to the live estimators' columns.

    A fault is a candidate when its row equals the signature on every live column and it
    raises a flag of every dead estimator (a fault that leaves an estimator untouched cannot
    have made it diverge).  The unique candidate, else ``unknown`` -- never ``none``: a dead
    estimator is itself something no fault-free plant does.

    Examples
    --------
    >>> from runtime.contract.loader import load_manifest
    >>> dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    >>> e2 = [False, True, False]                       # E2 diverged
    >>> isolate_live(dm, [1, 0, 1, 1, 0, 1], e2)        # the pressure row on E1, E3
    'unknown'
    >>> isolate_live(dm, [1, 0, 1, 0, 0, 0], e2)        # flex seal: FS on every live estimator
    'flex_seal'
    """
    sig = np.asarray(signature, dtype=bool)
    if dm.active is not None:
        sig = sig & dm.active
    dead = np.asarray(dead, dtype=bool)
    live = live_columns(dm, dead)
    rows = dm.matrix.astype(bool)
    touches = (dm.touches if dm.touches is not None
               else rows.reshape(len(dm.faults), len(dm.parameters), -1).any(axis=1))
    fits = [f for i, f in enumerate(dm.faults)
            if np.array_equal(rows[i][live], sig[live]) and touches[i][dead].all()]
    return fits[0] if len(fits) == 1 else UNKNOWN


def _explaining(faults, rows, candidates, sig) -> str:
    """Of several candidates, the one single fault whose row holds every raised flag (the others
    would need a second fault to explain the flags); else ``unknown``."""
    whole = [f for f in candidates if not (sig & ~rows[faults.index(f)]).any()]
    return whole[0] if len(whole) == 1 else UNKNOWN


def exact_match(dm: DMatrix, signature) -> str | None:
    """The fault whose D-matrix row equals the signature exactly, else None."""
    sig = np.asarray(signature, dtype=int)
    if dm.active is not None:
        sig = sig * dm.active
    for i, f in enumerate(dm.faults):
        if np.array_equal(dm.matrix[i], sig):
            return f
    return None


def isolability(dm: DMatrix) -> dict:
    """Which pairs of faults have distinct rows; undetectable (all-zero) rows."""
    pairs, confused = [], []
    for i in range(len(dm.faults)):
        for j in range(i + 1, len(dm.faults)):
            (pairs if not np.array_equal(dm.matrix[i], dm.matrix[j]) else confused).append(
                [dm.faults[i], dm.faults[j]])
    undetectable = [f for i, f in enumerate(dm.faults) if not dm.matrix[i].any()]
    return {"isolable_pairs": pairs, "non_isolable_pairs": confused, "undetectable": undetectable}


# -- the D-matrix with one innovation (NIS) column per estimator ---------------------------------

@dataclass(frozen=True)
class ExtendedDMatrix:
    """The D-matrix with one NIS column per estimator after the parameter columns.

    ``matrix[i, j]`` is 1 when fault ``base.faults[i]`` raises flag ``columns[j]``.
    """

    base: DMatrix
    columns: tuple[str, ...]
    matrix: np.ndarray           # (n_faults, n_params * n_est + n_est), int
    estimator_of: np.ndarray     # (n_cols,) estimator index of each column
    parameter_of: np.ndarray     # (n_cols,) parameter index, -1 for a NIS column
    active: np.ndarray | None = None   # (n_cols,) bool: columns the configuration raises

    @property
    def n_parameter_columns(self) -> int:
        """How many of the columns are parameter flags (the NIS columns follow them)."""
        return int(np.sum(self.parameter_of >= 0))

    def mask(self, names) -> np.ndarray:
        """Boolean column mask of the columns a set of tests uses."""
        names = set(names)
        par = any(t != "nis" for t in names)           # every test but NIS flags the parameters
        m = np.where(self.parameter_of >= 0, par, "nis" in names).astype(bool)
        return m if self.active is None else m & self.active


def extended_dmatrix(manifest: dict, active=None, quiet_mask=None) -> ExtendedDMatrix:
    """Derive the D-matrix with NIS columns from which estimator uses which sensor and state.

    Notes
    -----
    A sensor fault corrupts the innovations of every estimator that uses the sensor: its NIS
    columns are the sensor's users.  A parameter fault changes a parameter that every estimator
    carries as an augmented state: the filter explains it by moving that state, so once it has
    followed, the innovations stay consistent.  Its NIS column is 1 only for an estimator that
    does *not* carry the parameter (none in a bank where every filter estimates every parameter,
    as the EHA bank does).

    ``active``: the parameter flags the bank's configuration raises (:func:`restrict`); a flag
    switched off is left out of every test's columns.  ``quiet_mask``: the quiet pairs of the
    configuration (:func:`quiet`).
    """
    dm = dmatrix_from_manifest(manifest)
    if quiet_mask is not None:
        dm = quiet(dm, quiet_mask)
    if active is not None:
        dm = restrict(dm, active)
    n_e, n_p = len(dm.estimators), len(dm.parameters)
    carries = np.ones((n_p, n_e), dtype=bool)
    for e, est in enumerate(manifest["bank"]):
        if "states" in est:                      # banks whose filters carry different states
            for p, name in enumerate(dm.parameters):
                carries[p, e] = name in est["states"]
    nis_rows = []
    n_s = int(np.sum(np.array(dm.kinds) == "sensor"))
    for i, kind in enumerate(dm.kinds):
        if kind == "sensor":
            nis_rows.append(dm.uses[i].astype(int))
        else:
            nis_rows.append((~carries[i - n_s]).astype(int))
    matrix = np.hstack([dm.matrix, np.array(nis_rows, dtype=int).reshape(len(dm.faults), n_e)])
    columns = tuple(dm.columns) + tuple(f"NIS{e + 1}" for e in range(n_e))
    est_of = np.concatenate([np.tile(np.arange(n_e), n_p), np.arange(n_e)])
    par_of = np.concatenate([np.repeat(np.arange(n_p), n_e), np.full(n_e, -1)])
    on = np.concatenate([np.ones(n_p * n_e, dtype=bool) if dm.active is None else dm.active,
                         np.ones(n_e, dtype=bool)])
    return ExtendedDMatrix(dm, columns, matrix, est_of, par_of, on)


def isolate_columns(xdm: ExtendedDMatrix, signature, mask) -> str:
    """The paper's isolation logic on the columns a test has (``mask``).

    A parameter fault when all of that parameter's (present) flags are up; a sensor fault when the
    estimators that use the sensor are flagged (by any of their columns) and those that do not are
    clean; else the unique D-matrix row equal to the signature on those columns; else ``unknown``.
    With only the parameter columns this is :func:`runtime.fdi.diagnosis.isolate`.
    """
    mask = np.asarray(mask, dtype=bool)
    sig = np.asarray(signature, dtype=bool) & mask
    if not sig.any():
        return NONE
    dm = xdm.base
    n_e = len(dm.estimators)
    flagged = np.zeros(n_e, dtype=bool)
    flagged[xdm.estimator_of[sig]] = True
    voiced = np.zeros(n_e, dtype=bool)             # estimators with a column in this test
    voiced[xdm.estimator_of[mask]] = True
    n_s = int(np.sum(np.array(dm.kinds) == "sensor"))
    candidates = []
    for i, fault in enumerate(dm.faults):
        if dm.kinds[i] == "process":
            row = xdm.matrix[i].astype(bool) & mask
            if row.any() and np.array_equal(row, sig):
                return fault          # its own row: also where a sensor matches by estimator
            cols = (xdm.parameter_of == i - n_s) & mask & xdm.matrix[i].astype(bool)
            if cols.any() and sig[cols].all():
                candidates.append(fault)
        else:
            users = dm.uses[i] & voiced
            if users.any() and flagged[users].all() and not flagged[~users].any():
                candidates.append(fault)
    if len(candidates) == 1:
        return candidates[0]
    exact = [f for i, f in enumerate(dm.faults)
             if np.array_equal(xdm.matrix[i, mask].astype(bool), sig[mask])]
    if len(exact) == 1:
        return exact[0]
    return _explaining(dm.faults, xdm.matrix.astype(bool) & mask, candidates, sig)
