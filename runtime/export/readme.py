"""The generated README.md of an exported package (API, build, conformance, measured sizes)."""

from __future__ import annotations

from .template import fill, template_text


def _threshold_text(v) -> str:
    """``0.2``, ``off``, or ``E1 0.35 / E2 0.5 / E3 off`` (one per estimator)."""
    if isinstance(v, dict):
        return " / ".join(f"{e} {_threshold_text(x)}" for e, x in v.items())
    return "off" if v is None else f"{v:g}"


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
    return "\n".join(rows + notes + _emulated(meas))


def _emulated(meas: dict) -> list[str]:
    """The time per step on the ARM target: QEMU's instruction count and the estimate from it."""
    arm = [t for t in meas["targets"] if "emulated" in t]
    if not arm:
        return []
    out = ["", "Time per step on the target (`qemu-arm` counts instructions, not cycles; the "
           "cycles are that count times an assumed CPI, at an assumed clock):", "",
           "| target | period | instructions per sample | cycles (assumed CPI) | us per sample "
           "(clock) | highest rate at 50 % load |", "|---|---|---:|---:|---:|---:|"]
    for t in arm:
        e = t["emulated"]
        if e.get("skipped"):
            out.append(f"| {t['target']} | {meas.get('T_s', '-')} | skipped: {e['skipped']} "
                       "| - | - | - |")
            continue
        out.append(f"| {t['target']} | {meas.get('T_s', 0) * 1e6:g} us | "
                   f"{e['instructions_per_sample']:,.0f} | {e['cycles_per_sample']:,} "
                   f"(CPI {e['cpi_assumed']:g}) | {e['us_per_sample']:.1f} "
                   f"({e['clock_mhz']:g} MHz) | {e['max_rate_hz_at_50pct'] / 1e3:.1f} kHz |")
    out += ["", "Counted over the second half of `conformance/fault-free.csv` (the difference of "
            "two runs of a driver that steps the first half and the whole recording, so start-up "
            "cancels) with " + next((t["emulated"]["emulator"] for t in arm
                                     if not t["emulated"].get("skipped")), "qemu-arm")
            + ". CPI 1.5 assumes code and data in zero-wait-state memory (TCM, or flash behind "
            "the M7's cache / the M4's ART accelerator); the FPU's divisions and square roots "
            "take 14 (single) to about 30 (double) cycles. Run the step on the board with its "
            "cycle counter (DWT_CYCCNT) before relying on the rate."]
    return out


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
        "THRESHOLDS": ", ".join(f"{k} {_threshold_text(v)}"
                                for k, v in summary["thresholds_rel"].items()),
        "DIAG_LIST": ", ".join(summary["diagnosis_names"]),
        "FLAG_LIST": ", ".join(summary["flag_names"]),
    })
    return fill(template_text("README.md"), extra, "README.md")
