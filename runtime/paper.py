"""The paper's fault studies and its Table 2 (the D-matrix), reproduced end to end.

Cases (command 0.5 + 0.5 sin(18 t) deg, 0.5 s each): fault-free; LVDT signal failure at 0.15 s;
pressure-transducer signal failure at 0.3 s; flex-seal stiffness stepped to 1800 kgf*m/deg and bulk
modulus stepped to 1000 kgf/cm^2 (the paper gives no time for these; 0.15 s here).  A sensor
"signal failure" is the ``zero`` mode (the signal is lost and reads 0); the other sensor modes are
run as well and reported in a second table.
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

# The other sensor fault modes, at the paper's times (values in SI).
OTHER_MODES = {
    "lvdt": [("stuck", {}), ("bias", {"value": 1e-3}), ("gain", {"scale": 0.5}),
             ("drift", {"value": 0.02}), ("noise", {"value": 0.5e-3})],
    "pressure": [("stuck", {}), ("bias", {"value": 2e6}), ("gain", {"scale": 0.5}),
                 ("drift", {"value": 20e6}), ("noise", {"value": 1e6})],
}
START = {"lvdt": 0.15, "pressure": 0.3}

# The paper's Table 2, as printed (FS flags 1-3, BM flags 1-3).
PAPER_TABLE = {
    "lvdt": {"FS": [1, 1, 0], "BM": [1, 1, 0]},
    "pressure": {"FS": [1, 0, 1], "BM": [1, 0, 1]},
    "flex_seal": {"FS": [1, 1, 1], "BM": [0, 0, 0]},
    "bulk_modulus": {"FS": [0, 0, 0], "BM": [1, 1, 1]},
}


def other_mode_cases() -> list[dict]:
    cases, seed = [], 10
    for target, modes in OTHER_MODES.items():
        for mode, extra in modes:
            seed += 1
            cases.append({"name": f"{target}-{mode}", "duration_s": DURATION_S, "seed": seed,
                          "command": COMMAND,
                          "fault": [{"target": target, "mode": mode, "start_s": START[target],
                                     **extra}]})
    return cases


def _bits(sig: dict) -> str:
    return " / ".join(f"{k} {''.join(map(str, v))}" for k, v in sig.items())


def _row(res: dict, fault: str | None) -> dict:
    paper = PAPER_TABLE.get(fault) if fault else None
    ms = (lambda v: None if v is None else round(v * 1e3, 2))
    return {
        "scenario": res["scenario"], "fault": fault or "none",
        "signature": res["signature"], "paper_row": paper,
        "diagnosis": res["diagnosis"], "expected": res["expected"],
        "match": (res["signature"] == paper if paper else res["diagnosis"] == "none")
        and res["diagnosis"] == res["expected"],
        "exact_match": res["exact_match"],
        "detection_ms": ms(res["detection_time_s"]), "isolation_ms": ms(res["isolation_time_s"]),
        "estimates": res["estimates"], "truth": res.get("truth"),
    }


def run_paper(out: str | Path, model: str = "eha", config=None, figures: bool = True,
              other_modes: bool = True) -> dict:
    """Run the paper's cases (and the other sensor modes); write dmatrix.md / dmatrix.json."""
    out = Path(out)
    bank = Bank(model, config)
    dm = dmatrix_from_manifest(bank.manifest)
    derived = {f: dm.signature_dict(dm.row(f)) for f in dm.faults}
    rows, others = [], []
    for case in PAPER_CASES:
        sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
        res = run_study(sc, out / sc.name, figures=figures, bank=bank)
        rows.append(_row(res, sc.expected() if sc.faults else None))
    if other_modes:
        for case in other_mode_cases():
            sc = parse_scenario({**case, "model": model}, f"paper:{case['name']}")
            res = run_study(sc, out / sc.name, figures=figures, recording=False, bank=bank)
            rows_o = _row(res, sc.expected())
            others.append(rows_o)
    all_match = all(r["match"] for r in rows)
    md = _markdown(rows, others, derived, bank)
    table = {"model": model, "all_match": all_match, "rows": rows, "other_modes": others,
             "derived_dmatrix": derived, "paper_dmatrix": PAPER_TABLE,
             "derived_equals_paper": all(derived.get(f) == PAPER_TABLE[f] for f in PAPER_TABLE),
             "config": bank.config.source}
    write_text(out / "dmatrix.md", md)
    write_json(out / "dmatrix.json", table)
    table["markdown_table"] = md.split("\n## ", 2)[1] if "\n## " in md else md
    return table


def _fmt_est(res_row: dict, key: str, factor: float) -> str:
    return " / ".join(f"{res_row['estimates'][e][key] * factor:.0f}" for e in res_row["estimates"])


def _markdown(rows, others, derived, bank) -> str:
    states = {s["fault"]: s for s in bank.manifest["states"] if s["kind"] == "parameter"}
    fs, bm = states["flex_seal"], states["bulk_modulus"]
    lines = ["# Paper reproduction: D-matrix (Table 2)", "",
             f"Model `{bank.model}`, configuration `{bank.config.source}`. Command 0.5 + 0.5 sin(18 t) deg, "
             "0.5 s per case, nonlinear two-chamber truth. Signatures are the latched flags "
             "(FS = flex-seal flags of E1 E2 E3, BM = bulk-modulus flags).", "",
             "## Table 2 reproduced", "",
             "| case | fault | obtained | paper | diagnosis | match | detected [ms] | isolated [ms] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = _bits(r["paper_row"]) if r["paper_row"] else "-"
        lines.append(f"| {r['scenario']} | {r['fault']} | {_bits(r['signature'])} | {paper} | "
                     f"{r['diagnosis']} | {'yes' if r['match'] else '**NO**'} | "
                     f"{r['detection_ms'] if r['detection_ms'] is not None else '-'} | "
                     f"{r['isolation_ms'] if r['isolation_ms'] is not None else '-'} |")
    lines += ["", "## Final estimates (mean of the last 50 ms; E1 / E2 / E3)", "",
              f"| case | Ksd [{fs['display_unit']}] | true | beta [{bm['display_unit']}] | true |",
              "|---|---|---|---|---|"]
    for r in rows:
        tr = r["truth"] or {}
        lines.append(f"| {r['scenario']} | {_fmt_est(r, 'flex_seal', fs['display_factor'])} | "
                     f"{tr.get('flex_seal', float('nan')) * fs['display_factor']:.0f} | "
                     f"{_fmt_est(r, 'bulk_modulus', bm['display_factor'])} | "
                     f"{tr.get('bulk_modulus', float('nan')) * bm['display_factor']:.0f} |")
    lines += ["", "## D-matrix derived from the bank's structure", "",
              "| fault | FS | BM |", "|---|---|---|"]
    for f, sig in derived.items():
        lines.append(f"| {f} | {''.join(map(str, sig['FS']))} | {''.join(map(str, sig['BM']))} |")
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
