"""examples/banks/eha-long-runs.toml on the paper's cases, as docs/robustness.md states it: every
diagnosis right, E3's beta flag gone from the signatures, the bulk-modulus fault isolated later;
and the D-matrix of the flags left still tells the four faults apart."""

from __future__ import annotations

import json

import pytest

from runtime.cli import main

from cli_support import REPO

BANK = REPO / "examples" / "banks" / "eha-long-runs.toml"


@pytest.fixture(scope="module")
def paper_long(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_long")
    assert main(["paper", "--config", str(BANK), "--out", str(out), "--no-figures",
                 "--no-html"]) == 0
    return {r["scenario"]: r for r in json.loads((out / "dmatrix.json").read_text())["rows"]}


def test_every_paper_case_is_diagnosed_right(paper_long):
    assert {k: r["diagnosis"] for k, r in paper_long.items()} == {
        "fault-free": "none", "lvdt-failure": "lvdt", "pressure-failure": "pressure",
        "flex-seal-fault": "flex_seal", "bulk-modulus-fault": "bulk_modulus"}


def test_the_signatures_lose_e3s_beta_flag_only(paper_long):
    sig = {k: r["signature"] for k, r in paper_long.items()}
    assert sig["pressure-failure"] == {"FS": [1, 0, 1], "BM": [1, 0, 0]}
    assert sig["bulk-modulus-fault"] == {"FS": [0, 0, 0], "BM": [1, 1, 0]}
    assert sig["lvdt-failure"] == {"FS": [1, 1, 0], "BM": [1, 1, 0]}
    assert sig["flex-seal-fault"] == {"FS": [1, 1, 1], "BM": [0, 0, 0]}
    assert all(s["BM"][2] == 0 for s in sig.values())


def test_the_bulk_modulus_fault_takes_longer_as_the_page_says(paper_long):
    # E2's beta must fall 50 % instead of E3's 35 %: 281 ms against the paper bank's 111 ms
    assert paper_long["bulk-modulus-fault"]["isolation_ms"] == pytest.approx(281.1, abs=1.0)
    assert paper_long["pressure-failure"]["isolation_ms"] == pytest.approx(5.37, abs=0.05)
