"""The paper's fault studies and its Table 2 (the D-matrix), reproduced end to end.

What to run and what the paper printed is data: ``examples/paper/paper.toml`` and the scenario
files beside it (the paper's cases: fault-free; LVDT signal failure at 0.15 s; pressure-transducer
signal failure at 0.3 s; flex-seal stiffness and bulk modulus steps at 0.15 s).  A sensor "signal
failure" is the ``zero`` mode (the signal is lost and reads 0); the other sensor modes listed
there are run as well and reported in a second table.

A model with other faults in its D-matrix runs the paper's cases it can diagnose plus one case
per further fault (:func:`paper_cases`); where the paper's Table 2 does not apply (other flags)
the rows are checked against the D-matrix the manifest states.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from ..engine.bank import Bank
from ..errors import ScenarioError
from ..io.atomic import write_json, write_text
from ..io.scenario import PAPER_COMMAND, fault_catalogue, parse_scenario
from ..io.tomlio import read_toml
from ..report.paper import paper_markdown
from .study import run_study


def paper_dir() -> Path:
    """``$EHAFDD_PAPER_DIR``, else ``examples/paper`` of the source checkout, else the copy an
    installed package carries in ``<prefix>/share/ehafdd/paper``."""
    env = os.environ.get("EHAFDD_PAPER_DIR")
    if env:
        return Path(env)
    source = Path(__file__).resolve().parents[2] / "examples" / "paper"
    if source.is_dir():
        return source
    return Path(sys.prefix) / "share" / "ehafdd" / "paper"


def paper_scenario(name: str) -> Path:
    """The scenario file of one of the paper's cases (``fault-free``, ``lvdt-failure``,
    ``pressure-failure``, ``flex-seal-fault``, ``bulk-modulus-fault``), in :func:`paper_dir`.

    Examples
    --------
    >>> paper_scenario("lvdt-failure").name
    'lvdt-failure.toml'
    """
    path = paper_dir() / f"{name}.toml"
    if not path.is_file():
        have = ", ".join(sorted(p.stem for p in paper_dir().glob("*.toml") if p.stem != "paper"))
        raise ScenarioError(f"paper case {name!r}: no {path}; the cases are: {have or 'none'}")
    return path


@dataclass(frozen=True)
class PaperData:
    """The reproduction's data: cases (scenario dicts), Table 2, extra and other-mode cases."""

    cases: list
    table2: dict
    extra_cases: dict
    default_case: dict
    other_modes: dict


def load_paper(folder: str | Path | None = None) -> PaperData:
    """Read ``paper.toml`` and its scenario files from ``folder`` (default :func:`paper_dir`)."""
    folder = Path(folder) if folder is not None else paper_dir()
    index = folder / "paper.toml"
    if not index.is_file():
        raise ScenarioError(f"{index}: no such file; the paper's cases are in examples/paper of "
                            "the source (give their folder, or set EHAFDD_PAPER_DIR)", field="cases")
    data = read_toml(index, ScenarioError)
    cases = [read_toml(folder / f"{name}.toml", ScenarioError) for name in data["cases"]]
    return PaperData(cases, data["table2"], data.get("extra_cases", {}),
                     data.get("default_case", {}), data.get("other_modes", {}))


def paper_cases(dm=None, paper: PaperData | None = None,
                simulated: tuple[str, ...] | None = None) -> list[dict]:
    """The paper's cases whose fault the bank can diagnose, then one per further D-matrix fault
    that the truth can simulate (``simulated``: the fault catalogue's targets; default all).

    Without a D-matrix: the paper's cases.
    """
    paper = paper or load_paper()
    base = paper.cases
    if dm is None:
        return list(base)
    cases = [c for c in base if not c.get("fault") or c["fault"][0]["target"] in dm.faults]
    covered = {c["fault"][0]["target"] for c in cases if c.get("fault")}
    seed = max(c["seed"] for c in base)
    duration = base[0]["duration_s"]
    for fault, kind in zip(dm.faults, dm.kinds):
        if fault in covered or (simulated is not None and fault not in simulated):
            continue
        seed += 1
        case = paper.extra_cases.get(fault, paper.default_case[kind])
        name = fault.replace("_", "-") + ("-failure" if kind == "sensor" else "-fault")
        cases.append({"name": name, "duration_s": duration, "seed": seed,
                      "command": PAPER_COMMAND.as_dict(), "fault": [{"target": fault, **case}]})
    return cases


def other_mode_cases(dm=None, paper: PaperData | None = None) -> list[dict]:
    """The other sensor modes of every sensor listed in ``paper.toml`` that the bank uses (all
    without ``dm``); seeds do not depend on which are run."""
    om = dict((paper or load_paper()).other_modes)
    duration = om.pop("duration_s", 0.5)
    seed = om.pop("first_seed", 11) - 1
    cases = []
    for target, spec in om.items():
        for extra in spec["modes"]:
            seed += 1
            if dm is not None and target not in dm.faults:
                continue
            cases.append({"name": f"{target}-{extra['mode']}", "duration_s": duration,
                          "seed": seed, "command": PAPER_COMMAND.as_dict(),
                          "fault": [{"target": target, "start_s": spec["start_s"], **extra}]})
    return cases


def _paper_row(fault: str | None, signature: dict, table2: dict) -> dict | None:
    """The paper's row of ``fault`` when it applies to this bank (same flags, three estimators)."""
    paper = table2.get(fault) if fault else None
    if paper is None or {k: len(v) for k, v in signature.items()} != {k: len(v)
                                                                      for k, v in paper.items()}:
        return None
    return paper


def _flagged_estimators(sig: dict) -> list[bool]:
    return [any(bits[e] for bits in sig.values()) for e in range(len(next(iter(sig.values()))))]


def _row(res: dict, fault: str | None, derived: dict | None = None,
         sensors: tuple[str, ...] = (), table2: dict | None = None,
         restricted: bool = False) -> dict:
    """One table row.  ``match``: the right diagnosis with the reference row (the paper's where
    it applies, else the derived D-matrix's; always the derived one for a bank configured to
    raise fewer flags, ``restricted``) -- exactly (``match_kind`` ``exact``) or, for a
    sensor fault, by the paper's estimator-level logic: flags in exactly the estimators that use
    the sensor (``by_estimator``)."""
    paper = _paper_row(fault, res["signature"], table2 or {})
    derived_row = (derived or {}).get(fault) if fault else None
    reference = derived_row if restricted else (paper or derived_row)
    ms = (lambda v: None if v is None else round(v * 1e3, 2))
    kind = None
    if fault is None:
        kind = "exact" if res["diagnosis"] == "none" else None
    elif reference is not None and res["signature"] == reference:
        kind = "exact"
    elif (reference is not None and fault in sensors
          and _flagged_estimators(res["signature"]) == _flagged_estimators(reference)):
        kind = "by_estimator"
    return {
        "scenario": res["scenario"], "fault": fault or "none",
        "signature": res["signature"], "paper_row": paper, "dmatrix_row": reference,
        "diagnosis": res["diagnosis"], "expected": res["expected"],
        "match": kind is not None and res["diagnosis"] == res["expected"],
        "match_kind": kind,
        "exact_match": res["exact_match"],
        "detection_ms": ms(res["detection_time_s"]), "isolation_ms": ms(res["isolation_time_s"]),
        "estimates": res["estimates"], "truth": res.get("truth"),
    }


def run_paper(out: str | Path, model: str = "eha", config=None, figures: bool = True,
              other_modes: bool = True, cases: str | Path | None = None,
              html: bool = True) -> dict:
    """Run the paper's cases (and the other sensor modes); write dmatrix.md / dmatrix.json
    (and each case's folder: result.json, figures, ``report.html`` unless ``html`` is False).

    ``cases`` is the folder of ``paper.toml`` and the scenario files (default :func:`paper_dir`).
    """
    out = Path(out)
    paper = load_paper(cases)
    t2 = paper.table2
    bank = Bank(model, config)
    model = bank.manifest["model"]           # a folder path (calibrated variant) -> its name
    dm = bank.dmatrix()                      # the manifest's, less any flag switched off
    restricted = dm.active is not None
    derived = {f: dm.signature_dict(dm.row(f)) for f in dm.faults}
    sensors = tuple(f for f, k in zip(dm.faults, dm.kinds) if k == "sensor")
    rows, others = [], []
    simulated = fault_catalogue(model).targets
    unsimulated = [f for f in dm.faults if f not in simulated]
    for case in paper_cases(dm, paper, simulated):
        sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
        res = run_study(sc, out / sc.name, figures=figures, bank=bank, html=html)
        rows.append(_row(res, sc.expected() if sc.faults else None, derived, sensors, t2,
                         restricted))
    if other_modes:
        for case in other_mode_cases(dm, paper):
            sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
            res = run_study(sc, out / sc.name, figures=figures, recording=False, bank=bank,
                            html=html)
            others.append(_row(res, sc.expected(), derived, sensors, t2, restricted))
    all_match = all(r["match"] for r in rows)
    md = paper_markdown(rows, others, derived, bank)
    table = {"model": model, "all_match": all_match, "rows": rows, "other_modes": others,
             "derived_dmatrix": derived, "paper_dmatrix": t2,
             "derived_equals_paper": all(derived.get(f) == t2[f] for f in t2),
             "config": bank.config.source,
             "constants_file": bank.manifest.get("constants_file"),
             "model_file": bank.manifest.get("model_file"),
             "sample_period": bank.manifest.get("sample_period"),
             "not_simulated": unsimulated}
    write_text(out / "dmatrix.md", md)
    write_json(out / "dmatrix.json", table)
    table["markdown_table"] = md.split("\n## ", 2)[1] if "\n## " in md else md
    return table
