"""The diagnosis matrix (D-matrix) derived from the bank's structure, and fault isolation.

Columns are the flags: for each augmented parameter (``FS`` for Ksd, ``BM`` for beta), one flag per
estimator.  Rows are the faults: each sensor used by the bank, then each parameter's process fault.

* A sensor fault corrupts every estimator that uses the sensor: all flags of those estimators rise.
* A parameter fault is seen by every estimator: all flags of that parameter rise.

Isolation follows the paper's logic: a parameter fault when all flags of one parameter are up; a
sensor fault when the estimators that use that sensor are flagged and those that do not are clean.
The exact row match is reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NONE, UNKNOWN = "none", "unknown"


@dataclass(frozen=True)
class DMatrix:
    """``matrix[i, j]`` is 1 when fault ``faults[i]`` raises flag ``columns[j]``."""

    faults: tuple[str, ...]
    kinds: tuple[str, ...]                 # "sensor" or "parameter"
    estimators: tuple[str, ...]
    parameters: tuple[str, ...]            # parameter state names (Ksd, beta)
    flags: tuple[str, ...]                 # flag prefix per parameter (FS, BM)
    matrix: np.ndarray                     # (n_faults, n_params * n_est), int
    uses: np.ndarray                       # (n_sensors, n_est) bool: estimator uses sensor

    @property
    def columns(self) -> list[str]:
        return [f"{f}{e + 1}" for f in self.flags for e in range(len(self.estimators))]

    def row(self, fault: str) -> np.ndarray:
        return self.matrix[self.faults.index(fault)]

    def signature_dict(self, row) -> dict[str, list[int]]:
        n = len(self.estimators)
        return {f: [int(v) for v in row[i * n:(i + 1) * n]] for i, f in enumerate(self.flags)}

    def format_row(self, row) -> str:
        return " / ".join(f"{f} {''.join(str(int(v)) for v in bits)}"
                          for f, bits in self.signature_dict(row).items())


def dmatrix_from_manifest(manifest: dict) -> DMatrix:
    """Derive the D-matrix from which estimator uses which sensor and watches which parameter."""
    bank = manifest["bank"]
    params = [s for s in manifest["states"] if s["kind"] == "parameter"]
    sensors = list(dict.fromkeys(s for e in bank for s in e["sensors"]))
    n_e, n_p = len(bank), len(params)
    uses = np.array([[s in e["sensors"] for e in bank] for s in sensors], dtype=bool)
    rows, kinds = [], []
    for si, _ in enumerate(sensors):
        rows.append(np.tile(uses[si].astype(int), n_p))
        kinds.append("sensor")
    for pi, _ in enumerate(params):
        r = np.zeros(n_p * n_e, dtype=int)
        r[pi * n_e:(pi + 1) * n_e] = 1
        rows.append(r)
        kinds.append("parameter")
    return DMatrix(tuple(sensors) + tuple(p["fault"] for p in params), tuple(kinds),
                   tuple(e["name"] for e in bank), tuple(p["name"] for p in params),
                   tuple(p["flag"] for p in params), np.array(rows, dtype=int), uses)


def isolate(dm: DMatrix, signature) -> str:
    """Diagnose one signature (flags in D-matrix column order) by the paper's logic.

    Returns a fault name, ``none`` (no flag) or ``unknown`` (no single fault explains it).
    """
    sig = np.asarray(signature, dtype=bool)
    if not sig.any():
        return NONE
    n_e = len(dm.estimators)
    per_param = sig.reshape(len(dm.parameters), n_e)
    flagged_est = per_param.any(axis=0)
    candidates = []
    for i, fault in enumerate(dm.faults):
        if dm.kinds[i] == "parameter":
            p = i - int(np.sum(np.array(dm.kinds) == "sensor"))
            if per_param[p].all():
                candidates.append(fault)
        else:
            users = dm.uses[i]
            if flagged_est[users].all() and not flagged_est[~users].any() and users.any():
                candidates.append(fault)
    if len(candidates) == 1:
        return candidates[0]
    exact = [f for i, f in enumerate(dm.faults) if np.array_equal(dm.matrix[i].astype(bool), sig)]
    if len(exact) == 1:
        return exact[0]
    return UNKNOWN


def exact_match(dm: DMatrix, signature) -> str | None:
    """The fault whose D-matrix row equals the signature exactly, else None."""
    sig = np.asarray(signature, dtype=int)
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
