"""The D-matrix derived from the bank structure against the paper's Table 2, and isolation logic."""

import itertools
import json

import pytest

from runtime.fdi.diagnosis import dmatrix_from_manifest, exact_match, isolability, isolate
from runtime.contract.loader import load_manifest

# Table 2 of the paper, typed from the paper (FS flags 1-3, then BM flags 1-3).
PAPER = {
    "lvdt": [1, 1, 0, 1, 1, 0],
    "pressure": [1, 0, 1, 1, 0, 1],
    "flex_seal": [1, 1, 1, 0, 0, 0],
    "bulk_modulus": [0, 0, 0, 1, 1, 1],
}


@pytest.fixture(scope="module")
def dm():
    return dmatrix_from_manifest(load_manifest("eha"))


def test_derived_dmatrix_equals_paper_table(dm):
    assert dm.columns == ["FS1", "FS2", "FS3", "BM1", "BM2", "BM3"]
    assert set(dm.faults) == set(PAPER)
    for fault, row in PAPER.items():
        assert dm.row(fault).tolist() == row, fault


def test_rows_isolate_to_their_fault(dm):
    for fault, row in PAPER.items():
        assert isolate(dm, row) == fault
        assert exact_match(dm, row) == fault


def test_paper_logic_on_partial_patterns(dm):
    # sensor fault: the estimators using the sensor are flagged (any of their flags), the other clean
    assert isolate(dm, [1, 0, 0, 1, 1, 0]) == "lvdt"        # FS 100 / BM 110
    assert isolate(dm, [0, 0, 1, 1, 0, 0]) == "pressure"    # FS 001 / BM 100
    # parameter fault: all flags of one parameter, even with a transient extra flag
    assert isolate(dm, [1, 1, 1, 0, 0, 1]) == "flex_seal"   # FS 111 / BM 001
    assert isolate(dm, [0, 1, 0, 1, 1, 1]) == "bulk_modulus"
    assert isolate(dm, [0] * 6) == "none"
    assert isolate(dm, [1] * 6) == "unknown"                # both parameters: not a single fault
    assert isolate(dm, [0, 0, 0, 0, 1, 0]) == "unknown"     # only E2: no single fault explains it
    assert exact_match(dm, [1, 0, 0, 1, 1, 0]) is None


def test_every_signature_has_a_defined_outcome(dm):
    outcomes = {isolate(dm, bits) for bits in itertools.product([0, 1], repeat=6)}
    assert outcomes <= {"none", "unknown", *PAPER}


def test_all_faults_pairwise_isolable(dm):
    iso = isolability(dm)
    assert len(iso["isolable_pairs"]) == 6 and not iso["non_isolable_pairs"]
    assert not iso["undetectable"]


def test_dmatrix_follows_a_changed_bank(dm):
    """A bank with a fourth estimator on x changes the matrix the model side derives (and writes
    into the manifest); the runtime reads it with no code change."""
    import dataclasses

    from modelgen.analysis.isolability import fault_signature_matrix
    from modelgen.models import get_model
    from modelgen.spec import Estimator
    spec = get_model("eha")
    spec4 = dataclasses.replace(spec, bank=spec.bank + (Estimator("E4", ("x",)),))
    m = json.loads(json.dumps(load_manifest("eha")))
    m["bank"].append({"name": "E4", "measurements": ["x"], "measurement_indices": [0],
                      "sensors": ["lvdt"]})
    m["dmatrix"] = fault_signature_matrix(spec4).as_dict()
    d4 = dmatrix_from_manifest(m)
    assert d4.row("lvdt").tolist() == [1, 1, 0, 1, 1, 1, 0, 1]
    assert d4.row("pressure").tolist() == [1, 0, 1, 0, 1, 0, 1, 0]
    assert isolate(d4, d4.row("lvdt")) == "lvdt"
