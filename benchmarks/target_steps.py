"""Instructions per sample of the exported FDD step on a Cortex-M7 (double) and a Cortex-M4F
(float), counted by QEMU, at the paper's period and at slower ones; the highest sample rate each
sustains at 50 % load at an assumed clock and CPI.

Usage (from a checkout, after ``make``)::

    .venv/bin/python benchmarks/target_steps.py [--periods 1e-5,1e-4] [--model eha] [--json PATH]

Needs ``arm-none-eabi-gcc`` with newlib's libm and ``qemu-arm`` (Debian/Ubuntu:
``apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-user``); without them it says
so and exits 0 (CI does not depend on apt).  QEMU counts instructions, not cycles: the cycle
figures are the count times the CPI in ``runtime.export.measure.CLOCKS`` (an assumption, stated
in the table).  Each package is exported (with its conformance recordings) into a temporary
folder; the count is over the second half of its fault-free recording (after the warm-up).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path


def measure(model: str, periods: list[str], precisions=("double", "float")) -> list[dict]:
    """One row per (precision, period): the emulator's count and the clock-based estimate."""
    from modelgen.variant import variant_folder
    from runtime.export import export_package
    from runtime.export.measure import ARM, ARM_CC, QEMU, instructions_per_sample
    arm_cc, qemu = shutil.which(ARM_CC), shutil.which(QEMU)
    rows = []
    for precision in precisions:
        for period in periods:
            with tempfile.TemporaryDirectory() as tmp:
                pkg = Path(tmp) / "pkg"
                source = str(variant_folder(model, None, precision, sample_period=period))
                export_package(pkg, model, precision, source_dir=source, measure=False)
                P = next((pkg / "src").glob("*_fdd.h")).name[:-len("_fdd.h")]
                work = Path(tmp) / "work"
                work.mkdir()
                rec = pkg / "conformance" / "fault-free.csv"
                r = instructions_per_sample(pkg, P, "float" if precision == "float" else "double",
                                            rec, work, arm_cc, ARM[precision][1], qemu)
                m = json.loads((Path(source) / "manifest.json").read_text())
                r.update(model=model, precision=precision, T_s=m["T"],
                         discretisation=m["discretisation"])
                rows.append(r)
                print(f"{r['core']:>10} {precision:>6} T = {m['T']:g} s ({m['discretisation']}): "
                      f"{r['instructions_per_sample']:.0f} instructions per sample", file=sys.stderr)
    return rows


def markdown(rows: list[dict]) -> str:
    """The table of docs/deploying-c.md and the export README."""
    out = ["| core, precision | period (rate) | discretisation | instructions per sample (QEMU) "
           "| cycles at the assumed CPI | us per sample at the clock | highest rate at 50 % load |",
           "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['core']}, {r['precision']} | {r['T_s'] * 1e6:g} us "
                   f"({1 / r['T_s'] / 1e3:g} kHz) | {r['discretisation']} | "
                   f"{r['instructions_per_sample']:,.0f} | {r['cycles_per_sample']:,} "
                   f"(CPI {r['cpi_assumed']:g}) | {r['us_per_sample']:.1f} "
                   f"({r['clock_mhz']:g} MHz) | {r['max_rate_hz_at_50pct'] / 1e3:.1f} kHz |")
    return "\n".join(out)


def main(argv=None) -> int:
    """Measure and print the table (and write JSON); 0 also when the toolchain is absent."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="eha")
    ap.add_argument("--periods", default="1e-5,1e-4", help="comma-separated periods in s")
    ap.add_argument("--json", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    from runtime.export.measure import ARM_CC, QEMU
    missing = [t for t in (ARM_CC, QEMU) if shutil.which(t) is None]
    if missing:
        print(f"target_steps: skipped: {', '.join(missing)} not found; install with apt-get "
              "install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-user")
        return 0
    rows = measure(args.model, [p.strip() for p in args.periods.split(",") if p.strip()])
    print(markdown(rows))
    if args.json:
        from runtime.io.atomic import write_json
        write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
