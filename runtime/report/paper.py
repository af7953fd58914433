"""``dmatrix.md`` of ``ehafdd paper``: the reproduced Table 2 and estimates, for people."""

from __future__ import annotations

from ..io.scenario import PAPER_COMMAND


def _bits(sig: dict) -> str:
    return " / ".join(f"{k} {''.join(map(str, v))}" for k, v in sig.items())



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


def paper_markdown(rows, others, derived, bank) -> str:
    """``dmatrix.md``: Table 2 reproduced, final estimates, the D-matrix, other sensor modes."""
    params = bank.manifest.parameters
    est = " ".join(bank.manifest.estimator_names)
    legend = ", ".join(f"{s.flag} = {s.fault.replace('_', '-')} flags"
                       + (f" of {est}" if i == 0 else "") for i, s in enumerate(params))
    lines = ["# Paper reproduction: D-matrix (Table 2)", "",
             f"Model `{bank.model}`, configuration `{bank.config.source}`. Command "
             f"{PAPER_COMMAND.offset_deg} + {PAPER_COMMAND.amplitude_deg} sin({PAPER_COMMAND.omega_rad_s:g} t) deg, "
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
              f"{' / '.join(bank.manifest.estimator_names)})", "",
              "| case | " + " | ".join(f"{s.name} [{s.display_unit}] | true" for s in params)
              + " |", "|---|" + "---|---|" * len(params)]
    for r in rows:
        tr = r["truth"] or {}
        cells = []
        for s in params:
            f, nom = s.display_factor, s.nominal * s.display_factor
            cells += [_fmt_est(r, s.fault, f, nom),
                      _fmt_value(tr.get(s.fault, float("nan")) * f, nom)]
        lines.append(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    flags = [s.flag for s in params]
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
