"""Conformance data of an exported package: recordings simulated by the runtime and the runtime's
own diagnosis of them (``ehafdd diagnose``'s replay), written in the simple text format the
package's ``<m>_replay --check`` reads.

The cases are derived from the manifest's D-matrix (no model's names here): a fault-free run, the
first sensor reading zero, the last sensor dropping out (NaN samples longer than the dropout time)
and a step of the first parameter.  They are short (0.1-0.15 s at the model's rate), so the
package stays small; the tests replay the paper's full 0.5 s cases besides.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..engine.bank import Bank
from ..fdi.diagnosis import dmatrix_from_manifest
from ..io.recording import read_recording
from ..io.scenario import parse_scenario
from ..studies.study import MAX_STORED, replay, result_dict, simulate
from ..engine.truth import Truth

FORMAT = "ehafdd-conformance 1"
RTOL = {"double": 1e-9, "float": 1e-4}   # across compilers and targets; same-machine is ~exact


def default_cases(manifest: dict) -> list[dict]:
    """Scenario dicts (as in a scenario TOML) of the package's conformance recordings."""
    dm = dmatrix_from_manifest(manifest)
    sensors = [f for f, k in zip(dm.faults, dm.kinds) if k == "sensor"]
    params = [f for f, k in zip(dm.faults, dm.kinds) if k == "process"]
    cases = [{"name": "fault-free", "duration_s": 0.1, "seed": 11}]
    if sensors:
        cases.append({"name": f"{sensors[0]}-zero", "duration_s": 0.12, "seed": 12,
                      "fault": [{"target": sensors[0], "mode": "zero", "start_s": 0.05}]})
        cases.append({"name": f"{sensors[-1]}-dropout", "duration_s": 0.12, "seed": 13,
                      "fault": [{"target": sensors[-1], "mode": "dropout", "start_s": 0.05,
                                 "end_s": 0.075}]})
    if params:
        cases.append({"name": f"{params[0]}-step", "duration_s": 0.15, "seed": 14,
                      "fault": [{"target": params[0], "mode": "step", "start_s": 0.05,
                                 "scale": 0.5}]})
    return cases


def simulate_recording(case: dict, bank: Bank, path: Path, truth: Truth | None = None) -> Path:
    """Simulate one scenario dict with the runtime's truth and write its recording CSV."""
    data = dict(case, model=bank.model)
    scenario = parse_scenario(data, f"conformance case {case.get('name')}")
    simulate(scenario, bank, truth or Truth(bank.manifest["truth"]), Path(path))
    return Path(path)


def runtime_outputs(bank: Bank, path: Path) -> dict:
    """What the runtime's replay (``ehafdd diagnose``) makes of a recording, with sample indices.

    Returns result.json's dict plus ``flag_changes`` [(k, column, value)], ``first_alarm_k``,
    ``first_flag_k``, ``settled_k`` (-1 when absent), the signature and final flags as lists.
    """
    rec = read_recording(path, bank.input_names + bank.measurement_names, bank.T)
    t, data = rec.t, rec.data
    if len(t) > MAX_STORED:
        raise ValueError(f"{path}: {len(t)} samples; the runtime decimates runs longer than "
                         f"{MAX_STORED} samples, so conformance needs shorter recordings")
    sd = replay(bank, t, data, rec.ratio)
    res = result_dict(None, bank, sd, str(path), 0.0)
    ev = sd.evaluation
    T, t0 = bank.T, float(sd.t[0])

    def k_of(at):
        return -1 if at is None else int(round((at - t0) / T))

    flags = ev.flags.astype(np.int8)
    prev = np.vstack([np.zeros((1, flags.shape[1]), dtype=np.int8), flags[:-1]])
    ks, cols = np.nonzero(flags != prev)
    res.update({
        "flag_changes": [(int(k), int(c), int(flags[k, c])) for k, c in zip(ks, cols)],
        "first_alarm_k": k_of(ev.first_alarm_at), "first_flag_k": k_of(ev.first_flag_at),
        "settled_k": k_of(ev.settled_at), "signature_list": [int(v) for v in ev.signature],
        "final_flags_list": [int(v) for v in ev.final_flags], "n_samples": len(t),
    })
    return res


def expected_text(res: dict, bank: Bank, rtol: float) -> str:
    """The ``--check`` file of one recording."""
    names = [e for e in bank.names]
    faults = list(next(iter(res["estimates"].values())).keys()) if res["estimates"] else []
    lines = [FORMAT, f"rtol {rtol!r}", f"samples {res['n_samples']}",
             f"diagnosis {res['diagnosis']}", f"flag_diagnosis {res['flag_diagnosis']}",
             f"first_alarm {res['first_alarm'] or '-'}", f"first_alarm_k {res['first_alarm_k']}",
             f"first_flag_k {res['first_flag_k']}", f"settled_k {res['settled_k']}",
             "signature " + " ".join(map(str, res["signature_list"])),
             "final_flags " + " ".join(map(str, res["final_flags_list"])),
             f"flag_changes {len(res['flag_changes'])}"]
    lines += [f"{k} {c} {v}" for k, c, v in res["flag_changes"]]
    lines.append("estimates " + " ".join(repr(float(res["estimates"][e][f]))
                                         for e in names for f in faults))
    return "\n".join(lines) + "\n"


def write_conformance(folder: Path, manifest: dict, config, source_dir=None,
                      cases: list[dict] | None = None) -> list[dict]:
    """Simulate the cases into ``folder`` and write each one's expected outputs."""
    from ..errors import ConfigError
    if source_dir is not None:
        raise ConfigError("conformance data for a --source folder needs the runtime to load that "
                          "folder (issue #13); pass --no-conformance")
    folder.mkdir(parents=True, exist_ok=True)
    bank = Bank(manifest["model"], config)
    truth = Truth(manifest["truth"])
    precision = "float" if manifest.get("precision") == "float32" else "double"
    out = []
    for case in cases or default_cases(manifest):
        csv = simulate_recording(case, bank, folder / f"{case['name']}.csv", truth)
        res = runtime_outputs(bank, csv)
        (folder / f"{case['name']}.expected").write_text(
            expected_text(res, bank, RTOL[precision]), encoding="utf-8")
        out.append({"name": case["name"], "samples": res["n_samples"],
                    "diagnosis": res["diagnosis"], "first_alarm": res["first_alarm"]})
    return out
