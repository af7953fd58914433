"""Isolation that weighs which parameter flagged: a process row with a quiet estimator
(``residuals.quiet``) against a sensor that matches the same flags by estimator, in the runtime
and in the exported C alike, on the EMA (``examples/models/ema.py``) and on ``eha`` (where
nothing changes)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.contract.loader import load_manifest
from runtime.engine.bank import Bank
from runtime.export import export_package
from runtime.export.package import diagnosis_names
from runtime.fdi.diagnosis import UNKNOWN, dmatrix_from_manifest, isolate, quiet
from runtime.io.config import ConfigError, load_config, parse_config
from runtime.io.tomlio import read_toml

REPO = Path(__file__).resolve().parents[2]
EMA = REPO / "examples/models/ema.py"
SLOW = REPO / "examples/banks/ema-slow-e3.toml"
HERE = Path(__file__).resolve().parent


def paper_isolate(dm, sig) -> str:
    """The isolation before quiet rows, written out: a parameter fault when all its flags are
    up, a sensor when its estimators (and no other) are flagged, else the exact row, else the
    one candidate whose row holds every flag, else unknown."""
    sig = np.asarray(sig, dtype=bool)
    if not sig.any():
        return "none"
    n_e = len(dm.estimators)
    per = sig.reshape(len(dm.parameters), n_e)
    flagged = per.any(axis=0)
    n_s = sum(k == "sensor" for k in dm.kinds)
    rows = dm.matrix.astype(bool)
    cand = [f for i, f in enumerate(dm.faults)
            if (dm.kinds[i] == "process" and per[i - n_s].all())
            or (dm.kinds[i] == "sensor" and flagged[dm.uses[i]].all()
                and not flagged[~dm.uses[i]].any())]
    if len(cand) == 1:
        return cand[0]
    exact = [f for i, f in enumerate(dm.faults) if np.array_equal(rows[i], sig)]
    if len(exact) == 1:
        return exact[0]
    whole = [f for f in cand if not (sig & ~rows[dm.faults.index(f)]).any()]
    return whole[0] if len(whole) == 1 else UNKNOWN


def test_eha_reads_every_signature_as_before():
    dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    for bits in itertools.product([0, 1], repeat=dm.matrix.shape[1]):
        assert isolate(dm, bits) == paper_isolate(dm, bits), bits


@pytest.fixture(scope="module")
def ema_gen(tmp_path_factory):
    """The EMA generated outside the package (``EHAFDD_GENERATED_DIR``)."""
    gen = tmp_path_factory.mktemp("ema_gen")
    r = subprocess.run([sys.executable, "-m", "runtime", "generate", "--model", str(EMA),
                        "--out", str(gen)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    old = os.environ.get("EHAFDD_GENERATED_DIR")
    os.environ["EHAFDD_GENERATED_DIR"] = str(gen)
    yield gen
    if old is None:
        os.environ.pop("EHAFDD_GENERATED_DIR", None)
    else:
        os.environ["EHAFDD_GENERATED_DIR"] = old


def test_a_quiet_estimator_turns_the_encoder_pattern_into_the_winding_fault(ema_gen):
    manifest = json.loads((ema_gen / "ema" / "manifest.json").read_text())
    dm = dmatrix_from_manifest(manifest)
    weak = [1, 1, 0, 0, 0, 0]                              # WR 110 / VF 000
    assert dm.format_row(dm.row("encoder")) == "WR 110 / VF 110"
    assert isolate(dm, weak) == "encoder"                  # by estimator, as before
    cfg = load_config(manifest, SLOW)
    assert cfg.residuals.quiet == {"R": ("E3",)}
    dq = quiet(dm, cfg.residuals.quiet_mask(dm.parameters, dm.estimators))
    assert dq.format_row(dq.row("winding")) == "WR 110 / VF 000"
    assert dq.format_row(dq.row("encoder")) == "WR 110 / VF 110"     # sensor rows unchanged
    assert isolate(dq, weak) == "winding"
    assert isolate(dq, [1, 1, 1, 0, 0, 0]) == "winding"   # a strong fault still reaches E3
    assert isolate(dq, [1, 1, 0, 1, 1, 0]) == "encoder"
    assert isolate(dq, [1, 0, 1, 1, 0, 1]) == "current"


def test_quiet_is_validated(ema_gen):
    manifest = json.loads((ema_gen / "ema" / "manifest.json").read_text())
    raw = read_toml(SLOW, ConfigError)
    for bad, says in ((["E4"], "unknown estimator E4"), ("E3", "expected a list"),
                      (["E1", "E2", "E3"], "winding raises no flag")):
        data = json.loads(json.dumps(raw))
        data["residuals"]["quiet"] = {"R": bad}
        with pytest.raises(ConfigError, match=says) as exc:
            parse_config(data, manifest, "bank.toml")
        assert "residuals.quiet" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.codegen
def test_studies_with_and_without_quiet(ema_gen, tmp_path):
    from runtime.studies.study import run_study
    from runtime.io.scenario import load_scenario
    sc = load_scenario(REPO / "examples/models/ema-winding-fault.toml")
    slow = read_toml(SLOW, ConfigError)
    del slow["residuals"]["quiet"]
    plain = tmp_path / "slow.toml"
    import tomli_w
    plain.write_bytes(tomli_w.dumps(slow).encode())
    first = {}
    for name, cfg in (("without", plain), ("with", SLOW)):
        res = run_study(sc, tmp_path / name, config=str(cfg), figures=False, recording=False)
        first[name] = res["diagnoses"][0]["fault"]
        assert res["diagnosis"] == "winding"
    assert first == {"without": "encoder", "with": "winding"}


@pytest.mark.codegen
def test_the_exported_c_isolates_as_the_runtime(ema_gen, needs_cc, tmp_path):
    """Every signature (every estimator live, and with E3 dead) through the exported C's
    isolation of the EMA bank with the quiet winding row: the same verdict as the runtime."""
    pkg = tmp_path / "pkg"
    export_package(pkg, "ema", "double", config=SLOW, conformance=False, measure=False)
    subprocess.run(["make", "-s", f"CC={needs_cc}"], cwd=pkg, check=True, capture_output=True)
    from tests.export.test_c_rules import _driver, _run
    exe = _driver(needs_cc, pkg, "ema", "sequence.c", tmp_path / "seq")
    manifest = json.loads((pkg / "manifest.json").read_text())
    names = diagnosis_names(manifest)
    dm = Bank("ema", config=str(SLOW)).dmatrix()
    assert dm.format_row(dm.row("winding")) == "WR 110 / VF 000"
    sigs = [np.array(b) for b in itertools.product([0, 1], repeat=dm.matrix.shape[1])]
    segs = [(1, d, s * np.array([0 if d >> (j % 3) & 1 else 1 for j in range(6)]))
            for d in (0, 4) for s in sigs]
    out = _run([exe], stdin="".join(f"{n} {d} {' '.join(map(str, s))}\n"
                                    for n, d, s in segs)).stdout.splitlines()
    got = [names[int(ln.split()[1])] for ln in out if ln.startswith("cand ")]
    want = [isolate(dm, s, np.array([(d >> e) & 1 for e in range(3)], dtype=bool) if d else None)
            for _, d, s in segs]
    assert got == want
    assert got[int("110000", 2)] == "winding"              # WR 110 / VF 000, every one live
