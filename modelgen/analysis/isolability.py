"""The bank's theoretical fault signature matrix and what it can isolate.

Derived from the spec alone: every estimator raises one flag per augmented parameter
(``<flag><k>`` for the k-th estimator of the bank, e.g. ``FS1``, as the runtime's D-matrix); a
sensor fault disturbs every flag of each estimator that uses a measurement of that sensor; a
process fault (a change of one augmented parameter) raises that parameter's flag in every
estimator from which the parameter is observable.  Under a single-fault assumption two faults are
distinguishable when their rows differ, and a fault with an all-zero row is undetectable.  For
the paper's bank this reproduces its D-matrix (Table 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Mapping

from ..errors import ModelSpecError
from ..spec import ModelSpec


@dataclass(frozen=True)
class SignatureMatrix:
    """Rows are faults, columns are flags; ``matrix[i][j]`` is 1 when fault i raises flag j.

    ``kinds[i]`` is ``"sensor"`` or ``"process"``; ``flag_estimator[j]`` and
    ``flag_parameter[j]`` name the estimator and the parameter of flag j.
    """

    faults: tuple[str, ...]
    kinds: tuple[str, ...]
    flags: tuple[str, ...]
    flag_estimator: tuple[str, ...]
    flag_parameter: tuple[str, ...]
    matrix: tuple[tuple[int, ...], ...]

    def row(self, fault: str) -> tuple[int, ...]:
        """The signature of ``fault``: its row of the matrix.

        Raises
        ------
        ModelSpecError
            The matrix has no fault of that name.
        """
        try:
            return self.matrix[self.faults.index(fault)]
        except ValueError:
            raise ModelSpecError(f"fault: expected one of {', '.join(self.faults)}; "
                                 f"got {fault!r}") from None

    def as_dict(self) -> dict:
        """The matrix as the manifest's ``dmatrix`` entry (faults, kinds, flags with estimator and
        parameter, matrix)."""
        return {"faults": list(self.faults), "kinds": list(self.kinds), "flags": list(self.flags),
                "flag_estimator": list(self.flag_estimator),
                "flag_parameter": list(self.flag_parameter),
                "matrix": [list(r) for r in self.matrix]}


def fault_signature_matrix(spec: ModelSpec, observable: Mapping[str, Mapping[str, bool]] | None
                           = None) -> SignatureMatrix:
    """The theoretical fault signature (diagnosis) matrix of the bank.

    Parameters
    ----------
    spec : ModelSpec
    observable : mapping, optional
        ``observable[estimator][parameter name]``: whether the parameter is observable from that
        estimator's measurements (default: all).  A process fault raises no flag in an estimator
        that cannot see its parameter.

    Returns
    -------
    SignatureMatrix
        Sensor faults (in :meth:`ModelSpec.sensors` order) then process faults (parameter order);
        flags ordered by parameter, then by estimator (the paper's FS1 FS2 FS3 BM1 BM2 BM3).

    Examples
    --------
    >>> from modelgen.models import get_model
    >>> sig = fault_signature_matrix(get_model("eha"))
    >>> sig.flags
    ('FS1', 'FS2', 'FS3', 'BM1', 'BM2', 'BM3')
    >>> sig.row("lvdt"), sig.row("flex_seal")
    ((1, 1, 0, 1, 1, 0), (1, 1, 1, 0, 0, 0))
    """
    flags, f_est, f_par = [], [], []
    for q in spec.parameters:
        for k, e in enumerate(spec.bank):
            flags.append(f"{q.flag}{k + 1}")
            f_est.append(e.name)
            f_par.append(q.name)
    sensors_of = {e.name: {spec.measurement(m).sensor for m in e.measurements} for e in spec.bank}
    rows, faults, kinds = [], [], []
    for s in spec.sensors():
        faults.append(s)
        kinds.append("sensor")
        rows.append(tuple(int(s in sensors_of[e]) for e in f_est))
    for q in spec.parameters:
        faults.append(q.fault)
        kinds.append("process")
        rows.append(tuple(int(p == q.name and (observable is None or bool(observable[e][p])))
                          for e, p in zip(f_est, f_par)))
    if len(set(faults)) != len(faults):
        raise ModelSpecError(f"{spec.name}: a sensor and a parameter fault share a name "
                             f"({', '.join(faults)}); fault names must be unique")
    return SignatureMatrix(tuple(faults), tuple(kinds), tuple(flags), tuple(f_est), tuple(f_par),
                           tuple(rows))


def without_flags(sig: SignatureMatrix, off) -> SignatureMatrix:
    """The signature matrix of a bank configured not to raise the flags ``off`` (names such as
    ``BM1``: a threshold of ``inf`` in its configuration): each row keeps the flags it still
    raises.  :func:`isolability` of it says whether the flags left still detect and tell apart
    every fault.

    Examples
    --------
    >>> from modelgen.models import get_model
    >>> sig = without_flags(fault_signature_matrix(get_model("eha")), ["FS3", "BM1", "BM3"])
    >>> sig.row("bulk_modulus"), isolability(sig)["isolable"]["bulk_modulus"]
    ((0, 0, 0, 0, 1, 0), True)
    """
    off = set(off)
    unknown = sorted(off - set(sig.flags))
    if unknown:
        raise ModelSpecError(f"flags {', '.join(unknown)}: not flags of the bank; expected some "
                             f"of {', '.join(sig.flags)}")
    keep = tuple(int(f not in off) for f in sig.flags)
    rows = tuple(tuple(v * k for v, k in zip(r, keep)) for r in sig.matrix)
    return SignatureMatrix(sig.faults, sig.kinds, sig.flags, sig.flag_estimator,
                           sig.flag_parameter, rows)


def isolability(sig: SignatureMatrix) -> dict:
    """Which faults are detectable and which pairs are distinguishable.

    Returns
    -------
    dict
        ``detectable`` (fault -> bool), ``isolable_pairs`` (pairs of detectable faults with
        different rows), ``not_isolable_pairs`` (every other pair), ``strongly_isolable_pairs``
        (each fault raises a flag the other does not: isolable even when a flag may fail to
        rise), ``isolable`` (fault -> bool: detectable and distinguishable from every other
        fault) and ``warnings`` (text).
    """
    det = {f: any(r) for f, r in zip(sig.faults, sig.matrix)}
    pairs, not_pairs, strong = [], [], []
    for (a, ra), (b, rb) in combinations(zip(sig.faults, sig.matrix), 2):
        if det[a] and det[b] and ra != rb:
            pairs.append([a, b])
            a_only = any(x and not y for x, y in zip(ra, rb))
            b_only = any(y and not x for x, y in zip(ra, rb))
            if a_only and b_only:
                strong.append([a, b])
        else:
            not_pairs.append([a, b])
    iso = {f: det[f] and all(f not in p for p in not_pairs) for f in sig.faults}
    warnings = []
    for f in sig.faults:
        if not det[f]:
            warnings.append(f"fault {f!r} is undetectable: it raises no flag of the bank")
    for a, b in not_pairs:
        if det[a] and det[b]:
            warnings.append(f"faults {a!r} and {b!r} are not isolable: they raise the same flags")
    return {"detectable": det, "isolable": iso, "isolable_pairs": pairs,
            "not_isolable_pairs": not_pairs, "strongly_isolable_pairs": strong,
            "warnings": warnings}
