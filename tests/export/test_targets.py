"""Time per step on the ARM targets: the emulator's instruction count (``qemu-arm``), checked on
a loop of known length and on an exported package at 10 kHz.  Skipped, saying why, where the
cross toolchain or QEMU is not installed (CI does not depend on apt)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from runtime.export.measure import (ARM, ARM_CC, CLOCKS, QEMU, count_instructions,
                                    instructions_per_sample)

needs_arm = pytest.mark.skipif(shutil.which(ARM_CC) is None or shutil.which(QEMU) is None,
                               reason=f"{ARM_CC} or {QEMU} not installed (apt-get install "
                                      "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-user)")

LOOP = r"""void _start(void) {
  __asm__ volatile("ldr r0, =%d\n1: subs r0, r0, #1\n bne 1b\n"
                   "mov r0, #0\n mov r7, #1\n svc 0\n" ::: "r0", "r7");
}
"""


@needs_arm
@pytest.mark.parametrize("n", [1000, 250_000])
def test_the_count_is_exact_on_a_loop_of_known_length(tmp_path, n):
    """2 instructions per iteration, the load, push, two moves and the call: 2 n + 5."""
    src = tmp_path / "loop.c"
    src.write_text(LOOP % n)
    elf = tmp_path / "loop.elf"
    subprocess.run([ARM_CC, "-O2", *ARM["double"][1], "-nostartfiles", "-static", str(src),
                    "-o", str(elf)], check=True, capture_output=True)
    assert count_instructions(elf) == 2 * n + 5


@needs_arm
def test_a_10_khz_package_has_a_steady_cost_per_sample(tmp_path):
    """The exported step of the 10 kHz bank: counted over the second half of a recording; the
    cost is the same over another stretch of it (no start-up left in it), and the estimate
    follows from the stated clock and CPI."""
    from modelgen.variant import variant_folder
    from runtime.export import export_package
    pkg = tmp_path / "pkg"
    export_package(pkg, "eha", source_dir=variant_folder("eha", sample_period=1e-4),
                   measure=False)
    rec = pkg / "conformance" / "fault-free.csv"
    (tmp_path / "w").mkdir()
    r = instructions_per_sample(pkg, "eha", "double", rec, tmp_path / "w", shutil.which(ARM_CC),
                                ARM["double"][1])
    # measured 7,994 (RK4 at 100 us; the paper's Euler at 10 us: 3,661)
    assert 4_000 < r["instructions_per_sample"] < 16_000
    c = CLOCKS["double"]
    assert r["max_rate_hz_at_50pct"] == pytest.approx(
        0.5 * c["mhz"] * 1e6 / (r["instructions_per_sample"] * c["cpi"]), rel=1e-3)
    rows = rec.read_text().splitlines()
    short = tmp_path / "short.csv"
    short.write_text("\n".join(rows[:1 + 3 * (len(rows) - 1) // 4]) + "\n")
    (tmp_path / "w2").mkdir()
    r2 = instructions_per_sample(pkg, "eha", "double", short, tmp_path / "w2",
                                 shutil.which(ARM_CC), ARM["double"][1])
    assert r2["instructions_per_sample"] == pytest.approx(r["instructions_per_sample"], rel=0.05)
