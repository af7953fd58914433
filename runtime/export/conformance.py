"""Conformance data of an exported package: recordings simulated by the runtime and the runtime's
own diagnosis of them (``ehafdd diagnose``'s replay), written in the simple text format the
package's ``<m>_replay --check`` reads.

The cases are derived from the manifest's D-matrix and channels (no model's names here): a
fault-free run, the first sensor reading zero, the last sensor dropping out (NaN samples longer
than the dropout time), the first sensor stuck at its value, the first input stuck from the
start (the flags rise while the plant is never excited), a step of the first parameter, faults in sequence (the parameter step,
then the first sensor reading zero), bad samples (a +Inf and a 1e30 input sample, the last
measurement +Inf from some time on), a railed sensor (the first measurement at +Inf from some
time on), noise of large amplitude (in range) on every channel, two measurements swapped, a
constant command (holding still), too little data, and an estimator driven to divergence by a
stretch of noise that then recovers on clean data.  They are short (0.03-0.2 s at the model's
rate), so the package stays small; the tests replay the paper's full 0.5 s cases besides.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..engine.bank import Bank
from ..fdi.diagnosis import dmatrix_from_manifest
from ..io.recording import read_recording
from ..io.scenario import parse_scenario
from ..studies.data import MAX_STORED
from ..studies.replay import replay
from ..studies.result import result_dict
from ..studies.simulate import simulate
from ..engine.truth import Truth
from ..fdi.health import channel_range
from .package import diagnosis_names

FORMAT = "ehafdd-conformance 1"
RTOL = {"double": 1e-9, "float": 1e-4}   # across compilers and targets; same-machine is ~exact


def default_cases(manifest: dict) -> list[dict]:
    """Scenario dicts (as in a scenario TOML) of the package's conformance recordings.

    A case with ``edit`` is the simulated recording edited afterwards (:func:`edit_recording`).
    """
    dm = dmatrix_from_manifest(manifest)
    sensors = [f for f, k in zip(dm.faults, dm.kinds) if k == "sensor"]
    params = [f for f, k in zip(dm.faults, dm.kinds) if k == "process"]
    n_y = len(manifest["measurements"])
    cases = [{"name": "fault-free", "duration_s": 0.1, "seed": 11}]
    cases = _cases_after_fault_free(cases, sensors, params, n_y)
    return _stretched(cases, time_scale(manifest))


def time_scale(manifest: dict) -> float:
    """How much slower than the paper's EHA the model's bank settles: 1 up to a declared warm-up
    of 0.05 s (the EHA family's), else the warm-up over the EHA's 0.03 s.  The conformance
    cases' times are the EHA's this much longer, so a slower actuator's recordings get past its
    warm-up as the EHA's do."""
    warmup = ((manifest.get("default_config") or {}).get("residuals") or {}).get("warmup_s")
    if isinstance(warmup, bool) or not isinstance(warmup, (int, float)) or not warmup > 0.05:
        return 1.0
    return float(warmup) / 0.03


def _stretched(cases: list[dict], k: float) -> list[dict]:
    """``cases`` with every time (``*_s`` keys, in faults and edits too) multiplied by ``k``."""
    if k == 1.0:
        return cases

    def scale(d):
        if isinstance(d, dict):
            return {key: (v * k if key.endswith("_s") and isinstance(v, float) else
                          (v[0], v[1] * k) if key.endswith("_s") and isinstance(v, tuple) else
                          scale(v)) for key, v in d.items()}
        if isinstance(d, list):
            return [scale(x) for x in d]
        return d
    return [scale(c) for c in cases]


def _cases_after_fault_free(cases: list[dict], sensors: list, params: list, n_y: int
                            ) -> list[dict]:
    """The default cases in the EHA's times (:func:`default_cases` stretches them)."""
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
    if params and sensors:
        cases.append({"name": "sequence", "duration_s": 0.2, "seed": 15,
                      "fault": [{"target": params[0], "mode": "step", "start_s": 0.05,
                                 "scale": 0.5},
                                {"target": sensors[0], "mode": "zero", "start_s": 0.12}]})
    if sensors:
        cases.append({"name": f"{sensors[0]}-stuck", "duration_s": 0.12, "seed": 23,
                      "fault": [{"target": sensors[0], "mode": "stuck", "start_s": 0.05}]})
    cases.append({"name": "bad-samples", "duration_s": 0.12, "seed": 16,
                  "edit": {"input_inf_s": 0.04, "input_huge_s": 0.06,
                           "measurement_inf_from_s": (n_y - 1, 0.09)}})
    cases.append({"name": "railed", "duration_s": 0.12, "seed": 17,
                  "edit": {"measurement_inf_from_s": (0, 0.05)}})
    cases.append({"name": "noise", "duration_s": 0.12, "seed": 18,
                  "edit": {"noise_from_s": 0.04, "noise_factor": 200.0}})
    if n_y >= 2:
        cases.append({"name": "swapped", "duration_s": 0.12, "seed": 19,
                      "edit": {"swap": (0, 1)}})
    cases.append({"name": "input-stuck", "duration_s": 0.15, "seed": 24,
                  "edit": {"input_held_from_s": 0.0}})
    cases.append({"name": "holding-still", "duration_s": 0.1, "seed": 20,
                  "command": {"amplitude_deg": 0.0}})
    cases.append({"name": "too-little-data", "duration_s": 0.03, "seed": 21})
    cases.append({"name": "divergence-recovery", "duration_s": 0.2, "seed": 22,
                  "edit": {"noise_from_s": 0.04, "noise_to_s": 0.06, "noise_factor": 1e6}})
    return cases


def _amplitude(channel: dict, factor: float) -> float:
    """Noise of ``factor`` times the channel's noise, kept inside its declared range."""
    lo, hi = channel_range(channel)
    amp = factor * max(channel.get("noise_std", 0.0), 1e-12)
    if math.isfinite(lo) and math.isfinite(hi):
        amp = min(amp, 0.25 * (hi - lo))
    return amp


def edit_recording(path: Path, edit: dict, manifest: dict, seed: int) -> None:
    """Edit a simulated recording in place (the CSV's text, as a test stand's file would be):

    ``input_inf_s`` / ``input_huge_s``: the first input +Inf / 1e30 at the sample of that time;
    ``measurement_inf_from_s`` (j, t): measurement j +Inf from t on;
    ``noise_from_s`` (to ``noise_to_s``, else the end): every channel replaced by noise of
    ``noise_factor`` times its noise about its mean (inside its declared range);
    ``swap`` (i, j): measurements i and j exchanged;
    ``input_held_from_s``: the first input frozen at its value of that time (the rest of the
    recording unexcited, its flags held or, where the filter still knows a parameter, reassessed).
    """
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    t = np.array([float(r[0]) for r in rows])
    channels = manifest["inputs"] + manifest["measurements"]
    col = {c["name"]: header.index(c["name"]) for c in channels}
    n_u = len(manifest["inputs"])
    rng = np.random.default_rng(seed)

    def at(ts):
        return int(np.argmin(np.abs(t - ts)))
    if "input_inf_s" in edit:
        rows[at(edit["input_inf_s"])][col[channels[0]["name"]]] = "inf"
    if "input_huge_s" in edit:
        rows[at(edit["input_huge_s"])][col[channels[0]["name"]]] = "1e30"
    if "measurement_inf_from_s" in edit:
        j, ts = edit["measurement_inf_from_s"]
        for r in rows[at(ts):]:
            r[col[channels[n_u + j]["name"]]] = "inf"
    if "noise_from_s" in edit:
        a = at(edit["noise_from_s"])
        b = at(edit["noise_to_s"]) if "noise_to_s" in edit else len(rows)
        for c in channels:
            i = col[c["name"]]
            mean = float(np.nanmean([float(r[i]) for r in rows]))
            lo, hi = channel_range(c)
            amp = _amplitude(c, edit["noise_factor"])
            for r in rows[a:b]:
                r[i] = repr(float(np.clip(mean + amp * rng.standard_normal(), lo, hi)))
    if "input_held_from_s" in edit:
        i = col[channels[0]["name"]]
        a = at(edit["input_held_from_s"])
        for r in rows[a:]:
            r[i] = rows[a][i]
    if "swap" in edit:
        i, j = (col[channels[n_u + m]["name"]] for m in edit["swap"])
        for r in rows:
            r[i], r[j] = r[j], r[i]
    path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")


def simulate_recording(case: dict, bank: Bank, path: Path, truth: Truth | None = None) -> Path:
    """Simulate one scenario dict with the runtime's truth and write its recording CSV (edited
    afterwards when the case has an ``edit``)."""
    data = {k: v for k, v in case.items() if k != "edit"}
    # the bank itself: a folder outside generated/ (a model file's, a variant's) by its path
    data["model"] = str(bank.model) if ("/" in str(bank.model)) else bank.manifest["model"]
    scenario = parse_scenario(data, f"conformance case {case.get('name')}")
    simulate(scenario, bank, truth or Truth(bank.truth_ref), Path(path))
    if case.get("edit"):
        edit_recording(Path(path), case["edit"], bank.manifest, int(case.get("seed", 0)))
    return Path(path)


def runtime_outputs(bank: Bank, path: Path) -> dict:
    """What the runtime's replay (``ehafdd diagnose``) makes of a recording, with sample indices.

    Returns result.json's dict plus ``flag_changes`` [(k, column, value)], ``first_alarm_k``,
    ``first_flag_k``, ``settled_k`` (-1 when absent), the signature and final flags as lists,
    and for the sequence monitor ``diagnoses_k`` [(code, start_k, settled_k, cleared_k)],
    ``held``, ``live_list`` and ``recoveries_list``.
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
    code = {n: i for i, n in enumerate(diagnosis_names(bank.manifest))}
    health = res["filter_health"]
    held = (res.get("excitation") or {}).get("held")
    if held is None:      # from the excitation the flags were gated with (the last sample's)
        enabled = ev.inputs[3] if len(ev.inputs) > 3 else None
        held = bool(enabled is not None and len(enabled) and not enabled[-1])
    res.update({
        "flag_changes": [(int(k), int(c), int(flags[k, c])) for k, c in zip(ks, cols)],
        "first_alarm_k": k_of(ev.first_alarm_at), "first_flag_k": k_of(ev.first_flag_at),
        "settled_k": k_of(ev.settled_at), "signature_list": [int(v) for v in ev.signature],
        "final_flags_list": [int(v) for v in ev.final_flags], "n_samples": sd.n_samples,
        "diagnoses_k": [(code[d["fault"]], k_of(d["start_s"]), k_of(d["settled_at_s"]),
                         k_of(d.get("cleared_at_s"))) for d in res["diagnoses"]],
        "held": bool(held),
        # live at the end: the runtime's own mask where it reports one, else not diverged
        "live_list": [int(h["live"]) if "live" in h else int(not h["status"])
                      for h in (health[e] for e in bank.names)],
        "recoveries_list": [int(health[e].get("recoveries", 0)) for e in bank.names],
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
    lines.append(f"held {int(res['held'])}")
    lines.append("live " + " ".join(map(str, res["live_list"])))
    lines.append(f"diagnoses {len(res['diagnoses_k'])}")
    lines += [" ".join(map(str, d)) for d in res["diagnoses_k"]]
    lines.append("recoveries " + " ".join(map(str, res["recoveries_list"])))
    return "\n".join(lines) + "\n"


def write_conformance(folder: Path, manifest: dict, config, source_dir=None,
                      cases: list[dict] | None = None) -> list[dict]:
    """Simulate the cases into ``folder`` and write each one's expected outputs (with the bank
    of ``source_dir`` when given: a calibrated variant's folder is loaded like a model)."""
    folder.mkdir(parents=True, exist_ok=True)
    bank = Bank(str(source_dir) if source_dir is not None else manifest["model"], config)
    truth = Truth(bank.truth_ref)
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
