"""The paper's fault studies and its Table 2 (the D-matrix), reproduced end to end.

Cases (command 0.5 + 0.5 sin(18 t) deg, 0.5 s each): fault-free; LVDT signal failure at 0.15 s;
pressure-transducer signal failure at 0.3 s; flex-seal stiffness stepped to 1800 kgf*m/deg and bulk
modulus stepped to 1000 kgf/cm^2 (the paper gives no time for these; 0.15 s here).  A sensor
"signal failure" is the ``zero`` mode (the signal is lost and reads 0); the other sensor modes are
run as well and reported in a second table.

A model with other faults in its D-matrix (``eha_current``'s current sensor, ``eha_chambers``'
leakage) runs the paper's cases it can diagnose plus one case per further fault
(:func:`paper_cases`); where the paper's Table 2 does not apply (other flags) the rows are checked
against the D-matrix derived from the bank.
"""

from __future__ import annotations

from pathlib import Path

from .atomic import write_json, write_text
from .bank import Bank
from .diagnosis import dmatrix_from_manifest
from .scenario import parse_scenario
from .study import run_study

COMMAND = {"offset_deg": 0.5, "amplitude_deg": 0.5, "omega_rad_s": 18.0}
DURATION_S = 0.5

PAPER_CASES = [
    {"name": "fault-free", "duration_s": DURATION_S, "seed": 1, "command": COMMAND, "fault": []},
    {"name": "lvdt-failure", "duration_s": DURATION_S, "seed": 2, "command": COMMAND,
     "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]},
    {"name": "pressure-failure", "duration_s": DURATION_S, "seed": 3, "command": COMMAND,
     "fault": [{"target": "pressure", "mode": "zero", "start_s": 0.3}]},
    {"name": "flex-seal-fault", "duration_s": DURATION_S, "seed": 4, "command": COMMAND,
     "fault": [{"target": "flex_seal", "mode": "step", "start_s": 0.15, "scale": 1800.0 / 800.0}]},
    {"name": "bulk-modulus-fault", "duration_s": DURATION_S, "seed": 5, "command": COMMAND,
     "fault": [{"target": "bulk_modulus", "mode": "step", "start_s": 0.15,
                "scale": 1000.0 / 7000.0}]},
]

# Faults beyond the paper's, for models whose D-matrix has them: the sensor fails like the
# pressure transducer (signal lost at 0.3 s); a process fault is a step at 0.15 s.
EXTRA_CASES = {
    "current": {"mode": "zero", "start_s": 0.3},
    "leakage": {"mode": "step", "start_s": 0.15, "scale": 2.5},
}
DEFAULT_CASE = {"sensor": {"mode": "zero", "start_s": 0.3},
                "parameter": {"mode": "step", "start_s": 0.15, "scale": 2.0}}

# The other sensor fault modes, at the paper's times (values in SI).
OTHER_MODES = {
    "lvdt": [("stuck", {}), ("bias", {"value": 1e-3}), ("gain", {"scale": 0.5}),
             ("drift", {"value": 0.02}), ("noise", {"value": 0.5e-3})],
    "pressure": [("stuck", {}), ("bias", {"value": 2e6}), ("gain", {"scale": 0.5}),
                 ("drift", {"value": 20e6}), ("noise", {"value": 1e6})],
    "current": [("stuck", {}), ("bias", {"value": 2e-3}), ("gain", {"scale": 0.5}),
                ("drift", {"value": 0.02}), ("noise", {"value": 1e-3})],
}
START = {"lvdt": 0.15, "pressure": 0.3, "current": 0.3}

# The paper's Table 2, as printed (FS flags 1-3, BM flags 1-3).
PAPER_TABLE = {
    "lvdt": {"FS": [1, 1, 0], "BM": [1, 1, 0]},
    "pressure": {"FS": [1, 0, 1], "BM": [1, 0, 1]},
    "flex_seal": {"FS": [1, 1, 1], "BM": [0, 0, 0]},
    "bulk_modulus": {"FS": [0, 0, 0], "BM": [1, 1, 1]},
}


def paper_cases(dm=None) -> list[dict]:
    """The paper's cases whose fault the bank can diagnose, then one per further D-matrix fault.

    Without a D-matrix: the paper's cases.
    """
    if dm is None:
        return list(PAPER_CASES)
    cases = [c for c in PAPER_CASES if not c["fault"] or c["fault"][0]["target"] in dm.faults]
    covered = {c["fault"][0]["target"] for c in cases if c["fault"]}
    seed = max(c["seed"] for c in PAPER_CASES)
    for fault, kind in zip(dm.faults, dm.kinds):
        if fault in covered:
            continue
        seed += 1
        case = EXTRA_CASES.get(fault, DEFAULT_CASE[kind])
        name = fault.replace("_", "-") + ("-failure" if kind == "sensor" else "-fault")
        cases.append({"name": name, "duration_s": DURATION_S, "seed": seed, "command": COMMAND,
                      "fault": [{"target": fault, **case}]})
    return cases


def other_mode_cases(dm=None) -> list[dict]:
    """The other sensor modes of every sensor in ``OTHER_MODES`` the bank uses (all without
    ``dm``); seeds do not depend on which are run."""
    cases, seed = [], 10
    for target, modes in OTHER_MODES.items():
        for mode, extra in modes:
            seed += 1
            if dm is not None and target not in dm.faults:
                continue
            cases.append({"name": f"{target}-{mode}", "duration_s": DURATION_S, "seed": seed,
                          "command": COMMAND,
                          "fault": [{"target": target, "mode": mode, "start_s": START[target],
                                     **extra}]})
    return cases


def _bits(sig: dict) -> str:
    return " / ".join(f"{k} {''.join(map(str, v))}" for k, v in sig.items())


def _paper_row(fault: str | None, signature: dict) -> dict | None:
    """The paper's row of ``fault`` when it applies to this bank (same flags, three estimators)."""
    paper = PAPER_TABLE.get(fault) if fault else None
    if paper is None or {k: len(v) for k, v in signature.items()} != {k: len(v)
                                                                      for k, v in paper.items()}:
        return None
    return paper


def _flagged_estimators(sig: dict) -> list[bool]:
    return [any(bits[e] for bits in sig.values()) for e in range(len(next(iter(sig.values()))))]


def _row(res: dict, fault: str | None, derived: dict | None = None,
         sensors: tuple[str, ...] = ()) -> dict:
    """One table row.  ``match``: the right diagnosis with the reference row (the paper's where
    it applies, else the derived D-matrix's) -- exactly (``match_kind`` ``exact``) or, for a
    sensor fault, by the paper's estimator-level logic: flags in exactly the estimators that use
    the sensor (``by_estimator``)."""
    paper = _paper_row(fault, res["signature"])
    reference = paper or ((derived or {}).get(fault) if fault else None)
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
              other_modes: bool = True) -> dict:
    """Run the paper's cases (and the other sensor modes); write dmatrix.md / dmatrix.json."""
    out = Path(out)
    bank = Bank(model, config)
    model = bank.manifest["model"]           # a folder path (calibrated variant) -> its name
    dm = dmatrix_from_manifest(bank.manifest)
    derived = {f: dm.signature_dict(dm.row(f)) for f in dm.faults}
    sensors = tuple(f for f, k in zip(dm.faults, dm.kinds) if k == "sensor")
    rows, others = [], []
    for case in paper_cases(dm):
        sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
        res = run_study(sc, out / sc.name, figures=figures, bank=bank)
        rows.append(_row(res, sc.expected() if sc.faults else None, derived, sensors))
    if other_modes:
        for case in other_mode_cases(dm):
            sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
            res = run_study(sc, out / sc.name, figures=figures, recording=False, bank=bank)
            rows_o = _row(res, sc.expected(), derived, sensors)
            others.append(rows_o)
    all_match = all(r["match"] for r in rows)
    md = _markdown(rows, others, derived, bank)
    table = {"model": model, "all_match": all_match, "rows": rows, "other_modes": others,
             "derived_dmatrix": derived, "paper_dmatrix": PAPER_TABLE,
             "derived_equals_paper": all(derived.get(f) == PAPER_TABLE[f] for f in PAPER_TABLE),
             "config": bank.config.source,
             "constants_file": bank.manifest.get("constants_file")}
    write_text(out / "dmatrix.md", md)
    write_json(out / "dmatrix.json", table)
    table["markdown_table"] = md.split("\n## ", 2)[1] if "\n## " in md else md
    return table


def _match_text(r: dict) -> str:
    if not r["match"]:
        return "**NO**"
    return "yes" if r["match_kind"] == "exact" else "yes (by estimator)"


def _fmt_value(value: float, nominal: float) -> str:
    """Whole units for parameters of hundreds (the paper's Ksd and beta), else 3 digits."""
    return f"{value:.0f}" if abs(nominal) >= 100 else f"{value:.3g}"


def _fmt_est(res_row: dict, key: str, factor: float, nominal: float = 1e3) -> str:
    return " / ".join(_fmt_value(res_row["estimates"][e][key] * factor, nominal)
                      for e in res_row["estimates"])


def _markdown(rows, others, derived, bank) -> str:
    params = [s for s in bank.manifest["states"] if s["kind"] == "parameter"]
    est = " ".join(e["name"] for e in bank.manifest["bank"])
    legend = ", ".join(f"{s['flag']} = {s['fault'].replace('_', '-')} flags"
                       + (f" of {est}" if i == 0 else "") for i, s in enumerate(params))
    lines = ["# Paper reproduction: D-matrix (Table 2)", "",
             f"Model `{bank.model}`, configuration `{bank.config.source}`. Command 0.5 + 0.5 sin(18 t) deg, "
             "0.5 s per case, nonlinear two-chamber truth. Signatures are the latched flags "
             f"({legend}).", "",
             "## Table 2 reproduced", "",
             "| case | fault | obtained | paper | diagnosis | match | detected [ms] | isolated [ms] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = (_bits(r["paper_row"]) if r["paper_row"] else
                 f"{_bits(r['dmatrix_row'])} (D-matrix)" if r.get("dmatrix_row") else "-")
        lines.append(f"| {r['scenario']} | {r['fault']} | {_bits(r['signature'])} | {paper} | "
                     f"{r['diagnosis']} | {_match_text(r)} | "
                     f"{r['detection_ms'] if r['detection_ms'] is not None else '-'} | "
                     f"{r['isolation_ms'] if r['isolation_ms'] is not None else '-'} |")
    lines += ["", "## Final estimates (mean of the last 50 ms; "
              f"{' / '.join(e['name'] for e in bank.manifest['bank'])})", "",
              "| case | " + " | ".join(f"{s['name']} [{s['display_unit']}] | true" for s in params)
              + " |", "|---|" + "---|---|" * len(params)]
    for r in rows:
        tr = r["truth"] or {}
        cells = []
        for s in params:
            f, nom = s["display_factor"], s["nominal"] * s["display_factor"]
            cells += [_fmt_est(r, s["fault"], f, nom),
                      _fmt_value(tr.get(s["fault"], float("nan")) * f, nom)]
        lines.append(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    flags = [s["flag"] for s in params]
    lines += ["", "## D-matrix derived from the bank's structure", "",
              "| fault | " + " | ".join(flags) + " |", "|---|" + "---|" * len(flags)]
    for f, sig in derived.items():
        lines.append(f"| {f} | " + " | ".join("".join(map(str, sig[k])) for k in flags) + " |")
    if others:
        lines += ["", "## Other sensor fault modes", "",
                  "| case | obtained | diagnosis | correct | detected [ms] | isolated [ms] |",
                  "|---|---|---|---|---|---|"]
        for r in others:
            lines.append(f"| {r['scenario']} | {_bits(r['signature'])} | {r['diagnosis']} | "
                         f"{'yes' if r['diagnosis'] == r['expected'] else '**no**'} | "
                         f"{r['detection_ms'] if r['detection_ms'] is not None else '-'} | "
                         f"{r['isolation_ms'] if r['isolation_ms'] is not None else '-'} |")
    return "\n".join(lines) + "\n"
