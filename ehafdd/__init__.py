"""ehafdd: compiled Extended Kalman Filter banks for fault detection and isolation in actuators.

This package is the public Python API: the names below are the supported ones, the same in every
release of a minor version (a change warns first).  They come from the model side
(:mod:`modelgen`: declaring a model, generating its C) and the runtime (:mod:`runtime`: running
banks, studies and diagnoses), which stay importable as the implementation packages.  Names are
resolved on first use, so ``import ehafdd`` is cheap and a runtime-only user never loads CasADi.

The modules of this package itself (:mod:`ehafdd.errors`, :mod:`ehafdd.contract`,
:mod:`ehafdd.command`) are the layer both sides share: they import neither.

Examples
--------
A study of the paper's LVDT failure, then its recording diagnosed, then the bank run on it
sample by sample, from Python:

>>> import ehafdd, tempfile
>>> scenario = ehafdd.load_scenario(ehafdd.paper_scenario("lvdt-failure"))
>>> out = tempfile.mkdtemp()
>>> result = ehafdd.run_study(scenario, out, figures=False)
>>> result["diagnosis"], result["signature"]
('lvdt', {'FS': [1, 1, 0], 'BM': [1, 1, 0]})
>>> ehafdd.diagnose(f"{out}/recording.csv").diagnosis
'lvdt'
>>> bank = ehafdd.Bank("eha")
>>> rec = ehafdd.read_recording(f"{out}/recording.csv", bank.input_names + bank.measurement_names,
...                             bank.T)
>>> run = bank.run(rec.data[:, :1], rec.data[:, 1:])
>>> run.x.shape[1:], bank.state_names
((3, 5), ['x', 'v', 'Pm', 'Ksd', 'beta'])
"""

from __future__ import annotations

import importlib

from .errors import EhafddError, InputError

#: public name -> the module that defines it
_API = {
    # the model side: declare a model, load one from a file
    "ModelSpec": "modelgen.spec", "Quantity": "modelgen.spec", "Measurement": "modelgen.spec",
    "AugmentedParameter": "modelgen.spec", "Constant": "modelgen.spec",
    "Estimator": "modelgen.spec", "TruthSpec": "modelgen.truth", "Sensor": "modelgen.truth",
    "get_model": "modelgen.models", "load_model_file": "modelgen.models",
    # the runtime: the contract, banks, scenarios, studies, recordings
    "Manifest": "runtime.contract.manifest", "load_manifest": "runtime.contract.loader",
    "available_models": "runtime.contract.loader",
    "Bank": "runtime.engine.bank", "BankRun": "runtime.engine.bank",
    "make_bank": "runtime.crossing",
    "BankConfig": "runtime.io.config", "load_config": "runtime.io.config",
    "Scenario": "runtime.io.scenario", "load_scenario": "runtime.io.scenario",
    "parse_scenario": "runtime.io.scenario",
    "run_study": "runtime.studies.study", "run_recording": "runtime.studies.study",
    "read_recording": "runtime.io.recording",
    "diagnose": "runtime.frames", "Diagnosis": "runtime.frames", "run_frame": "runtime.frames",
    "paper_scenario": "runtime.studies.paper",
}

__all__ = ["EhafddError", "InputError"] + list(_API)  # noqa: PLE0605  (the lazy names)


def __getattr__(name: str):
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'ehafdd' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value                      # resolved once
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
