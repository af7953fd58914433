"""The generated README.md of an exported package (API, build, conformance, measured sizes)."""

from __future__ import annotations

from .template import fill, template_text


def _table(meas: dict | None) -> str:
    if not meas:
        return ("Not measured in this export (`--no-measure`); export again without it to have "
                "sizes and timings written here.")
    rows = ["| target | compiler flags | .text | .data | .bss | state (bytes) | stack per step "
            "(bytes) | ns per sample (step / bank alone) |",
            "|---|---|---:|---:|---:|---:|---:|---|"]
    for t in meas["targets"]:
        if t.get("skipped"):
            rows.append(f"| {t['target']} | - | - | - | - | - | - | skipped: {t['skipped']} |")
            continue
        timing = t.get("timing")
        ns = (f"{timing['fdd_ns_per_sample']:.0f} / {timing['bank_ns_per_sample']:.0f} "
              f"(ratio {timing['ratio_fdd_to_bank']:.3f})" if timing else "- (not run here)")
        rows.append(f"| {t['target']} | `{t['flags']}` | {t['text']} | {t['data']} | {t['bss']} "
                    f"| {t['state_bytes']} | {t['stack_step']} | {ns} |")
    notes = [
        "",
        f"Measured by `ehafdd export` on {meas['machine']} with {meas['compiler']}"
        + (f" and {meas['cross_compiler']}" if meas.get("cross_compiler") else "") + ".",
        "`.text/.data/.bss`: `size` of the library object (`.text` includes the read-only "
        "tables); state: `sizeof(" + meas["state_type"] + ")`, the caller's (in `.bss` when "
        "static), the whole memory of the FDD (no excitation window: rule R2).",
        "Stack per step: the deepest call chain from the step function in GCC's "
        "`-fcallgraph-info=su` (`-fstack-usage` per function; an indirect call counts as the "
        "deepest function of the object).",
        "ns per sample: CPU time (`clock()`), best of the repeats, over a conformance recording "
        f"(`{meas['bench_command']}`).",
        "Undefined symbols of the library object (libm, libc, libgcc helpers): "
        + (", ".join(meas["libm"]) or "none") + ".",
    ]
    return "\n".join(rows + notes)


def readme_text(subs: dict, summary: dict) -> str:
    """The package's README.md from its template.

    Parameters
    ----------
    subs : dict
        The template substitutions of the package (names, sizes, the model).
    summary : dict
        The export summary: conformance cases, measurements, thresholds, diagnosis and flag names.
    """
    cases = summary.get("conformance") or []
    case_rows = "\n".join(f"| {c['name']} | {c['samples']} | {c['diagnosis']} | "
                          f"{c['first_alarm'] or '-'} |" for c in cases) or "| (none) | | | |"
    extra = dict(subs)
    extra.update({
        "SIZES_TABLE": _table(summary.get("measurements")),
        "CASE_ROWS": case_rows,
        "THRESHOLDS": ", ".join(f"{k} {v:g}" for k, v in summary["thresholds_rel"].items()),
        "DIAG_LIST": ", ".join(summary["diagnosis_names"]),
        "FLAG_LIST": ", ".join(summary["flag_names"]),
    })
    return fill(template_text("README.md"), extra, "README.md")
