"""Fixtures of tests/models/ (the model-change models): loaded banks and truths, shared per
session so that each library is built and loaded once, and a fault-study runner."""

from __future__ import annotations

import os
import shutil

import pytest

from runtime.engine.bank import Bank
from runtime.io.scenario import parse_scenario
from runtime.studies.study import run_study
from runtime.engine.truth import Truth

CMD = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}


@pytest.fixture(scope="session")
def banks():
    """``banks(name) -> Bank``, loaded once per session."""
    cache: dict[str, Bank] = {}

    def get(name: str) -> Bank:
        if name not in cache:
            cache[name] = Bank(name)
        return cache[name]
    return get


@pytest.fixture(scope="session")
def truths():
    cache: dict[str, Truth] = {}

    def get(name: str) -> Truth:
        if name not in cache:
            cache[name] = Truth(name)
        return cache[name]
    return get


@pytest.fixture
def study(tmp_path, banks):
    """``study(model, name, faults, seed=1, **command) -> result dict`` (no figures, no CSV)."""
    def run(model: str, name: str, faults: list[dict], seed: int = 1, **command) -> dict:
        data = {"name": name, "duration_s": 0.5, "seed": seed, "model": model,
                "command": {**CMD, **command}, "fault": faults}
        return run_study(parse_scenario(data, name), tmp_path / name, figures=False,
                         recording=False, bank=banks(model))
    return run


@pytest.fixture(scope="session")
def cc() -> str:
    """The C compiler runtime.contract.build would use; skip (saying why) when there is none."""
    env = os.environ.get("CC")
    for c in ([env] if env else ["cc", "gcc", "clang"]):
        if shutil.which(c):
            return shutil.which(c)
    pytest.skip("no C compiler ($CC, cc, gcc or clang on PATH) to compile the float build with")
