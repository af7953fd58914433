"""Sizes, stack and cost of an exported package, for its README.

For the host (the system C compiler) and, when ``arm-none-eabi-gcc`` is installed (Debian:
``apt-get install gcc-arm-none-eabi``), for a Cortex-M7 (double precision FPU) or a Cortex-M4F
(single precision FPU):

* ``.text/.data/.bss`` of the library object (``size``; ``.text`` includes read-only tables),
* the bytes of ``<m>_fdd_state`` (the caller's memory),
* the stack of one step: the deepest call chain from ``<m>_fdd_step`` in GCC's
  ``-fcallgraph-info=su`` graph (``-fstack-usage`` frames; an indirect call is counted as the
  deepest function of the object, the generated code has no recursion),
* the undefined symbols of the object (the libm and libc functions it needs),
* on the host only: ns per sample of the step and of the bank's loop alone (the replay tool's
  ``--bench`` on a conformance recording),
* on ARM, when ``qemu-arm`` is installed too (Debian: ``apt-get install qemu-user
  libnewlib-arm-none-eabi``): the instructions per sample of the step, counted by the emulator
  (:func:`instructions_per_sample`).  QEMU counts instructions, not cycles: a cycle figure is
  that count times an assumed CPI (:data:`CLOCKS`).
"""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..contract.build import find_compiler
from ..errors import BuildError

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
ARM = {"double": ("Cortex-M7 (arm-none-eabi, double-precision FPU)",
                  ["-mthumb", "-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard"]),
       "float": ("Cortex-M4F (arm-none-eabi, single-precision FPU)",
                 ["-mthumb", "-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"])}
ARM_CC = "arm-none-eabi-gcc"
ARM_MISSING = ("arm-none-eabi-gcc not found; install it (Debian/Ubuntu: apt-get install "
               "gcc-arm-none-eabi) and export again")
BENCH_REPEATS = 5
QEMU = "qemu-arm"
QEMU_MISSING = ("qemu-arm not found; install it (Debian/Ubuntu: apt-get install qemu-user "
                "libnewlib-arm-none-eabi) and export again to count instructions per sample")
# The clock and the cycles per instruction assumed for the highest sample rate at 50 % load
# (an estimate, not a measurement: QEMU counts instructions).  CPI 1.5 covers the FPU's
# multi-cycle divisions and square roots, load latencies and branch refills of these in-order
# cores, with code and data in zero-wait-state memory (TCM, or flash behind the M7's cache / the
# M4's ART accelerator).
CLOCKS = {"double": {"core": "Cortex-M7", "mhz": 216.0, "cpi": 1.5},
          "float": {"core": "Cortex-M4F", "mhz": 168.0, "cpi": 1.5}}
LOAD = 0.5
# the driver the emulator runs: the recording's rows as constants, init, the steps, exit(0)
# through the Linux EABI system call (qemu-arm's user mode; no libc start-up is needed)
_DRIVER = r"""#include "{P}_fdd.h"
static const {P}_real DATA[{rows}][{cols}] = {{
{data}
}};
static {P}_fdd_state fdd;
volatile int ehafdd_sink;
void _start(void) {{
  {P}_fdd_output out;
  long k;
  int j;
  {P}_fdd_init(&fdd);
  for (k = 0; k < NSTEPS; ++k) {{
    {P}_real u[{NU}], y[{NY}];
    for (j = 0; j < {NU}; ++j) u[j] = DATA[k][j];
    for (j = 0; j < {NY}; ++j) y[j] = DATA[k][{NU} + j];
    {P}_fdd_step(&fdd, u, y, &out);
  }}
  ehafdd_sink = (int)out.status;
  {{
    register int r0 __asm__("r0") = 0;
    register int r7 __asm__("r7") = 1;
    __asm__ volatile("svc 0" : : "r"(r0), "r"(r7) : "memory");
  }}
  for (;;) {{}}
}}
"""


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed (exit {proc.returncode}).\ncompiler output:\n"
                         f"{proc.stderr.strip()}")
    return proc.stdout


def stack_of(ci_text: str, root: str) -> int | None:
    """Deepest stack (bytes) of a call chain from ``root`` in a ``-fcallgraph-info=su`` graph."""
    own, edges = {}, {}
    for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', ci_text):
        m = re.search(r"(\d+) bytes", label)
        own[title] = int(m.group(1)) if m else 0
    for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci_text):
        edges.setdefault(src, []).append(dst)
    # an indirect call may reach any function that cannot itself reach an indirect call
    # (the generated step functions); that is a bound, as there is no recursion
    reaches, grew = {"__indirect_call"}, True
    while grew:
        grew = False
        for src, dsts in edges.items():
            if src not in reaches and reaches.intersection(dsts):
                reaches.add(src)
                grew = True
    indirect = [k for k in own if k not in reaches]
    memo: dict[str, int] = {}

    def depth(n: str, seen: frozenset) -> int:
        if n in memo:
            return memo[n]
        if n in seen:                 # recursion would make it unbounded; the code has none
            raise ValueError(f"call graph cycle through {n}")
        kids = edges.get(n, [])
        if n == "__indirect_call":
            kids = indirect
        d = own.get(n, 0) + max((depth(k, seen | {n}) for k in kids), default=0)
        memo[n] = d
        return d

    roots = [t for t in own if t == root or t.endswith(":" + root)]
    return depth(roots[0], frozenset()) if roots else None


def _sizes(size_tool: str, obj: Path) -> dict:
    out = _run([size_tool, str(obj)]).splitlines()
    text, data, bss = (int(v) for v in out[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


def _bss_of(size_tool: str, obj: Path) -> int:
    s = _sizes(size_tool, obj)
    return s["bss"] + s["data"]


def _target(cc: str, prefix: str, extra: list[str], pkg: Path, P: str, real: str,
            work: Path) -> dict:
    flags = ["-O2", *STRICT, *(["-Wdouble-promotion"] if real == "float" else []), *extra]
    obj = work / f"{P}_fdd.o"
    _run([cc, *flags, "-fstack-usage", "-fcallgraph-info=su", "-I", str(pkg / "src"), "-c",
          str(pkg / "src" / f"{P}_fdd.c"), "-o", str(obj)], cwd=work)
    size_tool = shutil.which(prefix + "size") or "size"
    nm_tool = shutil.which(prefix + "nm") or "nm"
    res = _sizes(size_tool, obj)
    ci = obj.with_suffix(".ci")
    res["stack_step"] = stack_of(ci.read_text(), f"{P}_fdd_step") if ci.is_file() else None
    undefined = [ln.split()[-1] for ln in _run([nm_tool, "-u", str(obj)]).splitlines()
                 if ln.strip()]
    res["undefined"] = sorted(undefined)
    probe = work / "probe.c"
    probe.write_text(f'#include "{P}_fdd.h"\n{P}_fdd_state probe_state;\n')
    _run([cc, *flags, "-I", str(pkg / "src"), "-c", str(probe), "-o", str(work / "probe.o")])
    res["state_bytes"] = _bss_of(size_tool, work / "probe.o")
    res["flags"] = " ".join(["-O2", *extra]) if extra else "-O2"
    return res


def _machine() -> str:
    model = ""
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                model = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.machine()} {model}".strip()


def bench(pkg: Path, P: str, real: str, recording: Path, repeats: int = BENCH_REPEATS,
          work: Path | None = None) -> dict:
    """Build the replay tool at -O2 and time the step against the bank alone on ``recording``."""
    import json
    pkg, recording = Path(pkg).resolve(), Path(recording).resolve()
    cc = find_compiler()
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(work or tmp) / f"{P}_replay"
        _run([cc, "-O2", *STRICT, *(["-Wdouble-promotion"] if real == "float" else []),
              "-I", str(pkg / "src"), str(pkg / "tools" / f"{P}_replay.c"),
              str(pkg / "src" / f"{P}_fdd.c"), "-lm", "-o", str(exe)])
        return json.loads(_run([str(exe), "--bench", str(repeats), str(recording)]))


def count_instructions(elf: Path, qemu: str = QEMU) -> int:
    """Guest instructions ``qemu-arm`` executes running ``elf`` to its exit.

    QEMU logs each translated block's instructions (``-d in_asm``) and each execution of a block
    (``-d exec``, chaining off so every execution is logged); the count is the sum over the
    executions of their block's length (the same count as ``-singlestep`` with one log line per
    instruction, 15x faster).  ``-cpu max`` runs the Thumb-2 and VFP code of either core.
    """
    proc = subprocess.Popen([qemu, "-cpu", "max", "-d", "in_asm,exec,nochain", "-D", "/dev/stdout",
                             str(elf)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sizes: dict[bytes, int] = {}
    pending = block = None
    total = 0
    for line in proc.stdout:
        if line.startswith(b"Trace"):
            if block is not None:              # the block translated last runs first
                pending, block = block, None
            tb = line.split(None, 3)[2]        # the host address of the translation
            if pending is not None:
                sizes[tb], pending = pending, None
            total += sizes[tb]
        elif line.startswith(b"IN:"):
            block = 0
        elif block is not None and line.startswith(b"0x"):
            block += 1
    err = proc.stderr.read().decode(errors="replace")
    if proc.wait() != 0:
        raise BuildError(f"{qemu} {elf} failed (exit {proc.returncode}): {err.strip()}")
    return total


def instructions_per_sample(pkg: Path, P: str, real: str, recording: Path, work: Path,
                            arm_cc: str, extra: list[str], qemu: str = QEMU) -> dict:
    """Instructions of one ``<P>_fdd_step`` on ARM, counted by ``qemu-arm`` over a recording.

    The driver runs the first ``n1`` and then ``n2`` samples of ``recording`` (the second half
    of it, after the warm-up); the difference of the two counts over ``n2 - n1`` is the steady
    cost of a sample (start-up, init and exit cancel).

    Returns
    -------
    dict
        ``instructions_per_sample``, ``samples`` ``[n1, n2]``, the ``emulator`` and the
        estimate at :data:`CLOCKS` (``cycles_per_sample``, ``us_per_sample``,
        ``max_rate_hz_at_50pct``, with the clock and CPI it assumes).
    """
    import csv
    with open(recording, newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    cols = len(rows[0]) - 1
    n2 = len(rows)
    n1 = n2 // 2
    lit = (lambda v: repr(float(v)) + ("f" if real == "float" else ""))  # noqa: E731
    data = ",\n".join("{" + ", ".join(lit(v) if v.strip().lower() not in ("nan", "")
                                       else "NAN" for v in r[1:]) + "}" for r in rows)
    header = (Path(pkg) / "src" / f"{P}_fdd.h").read_text()
    nu = int(re.search(rf"#define {P.upper()}_FDD_NU (\d+)", header).group(1))
    ny = int(re.search(rf"#define {P.upper()}_FDD_NY (\d+)", header).group(1))
    drv = work / "driver.c"
    drv.write_text("#include <math.h>\n" + _DRIVER.format(P=P, rows=n2, cols=cols, data=data,
                                                        NU=nu, NY=ny))
    counts = []
    for n in (n1, n2):
        elf = work / f"driver{n}.elf"
        _run([arm_cc, "-O2", "-std=c99", *extra, "-nostartfiles", "-static", "-I",
              str(Path(pkg) / "src"), f"-DNSTEPS={n}", str(drv),
              str(Path(pkg) / "src" / f"{P}_fdd.c"), "-lm", "-o", str(elf)], cwd=work)
        counts.append(count_instructions(elf, qemu))
    per = (counts[1] - counts[0]) / (n2 - n1)
    clock = CLOCKS[real]
    cycles = per * clock["cpi"]
    version = _run([qemu, "--version"]).splitlines()[0]
    return {"instructions_per_sample": round(per, 1), "samples": [n1, n2],
            "recording": Path(recording).name,
            "emulator": f"{version} (user mode, -cpu max; instructions, not cycles)",
            "core": clock["core"], "clock_mhz": clock["mhz"], "cpi_assumed": clock["cpi"],
            "cycles_per_sample": round(cycles), "us_per_sample": cycles / clock["mhz"],
            "max_rate_hz_at_50pct": LOAD * clock["mhz"] * 1e6 / cycles}


def _period(pkg: Path) -> float | None:
    """The package's sample period (its manifest's T), s."""
    import json
    try:
        return float(json.loads((Path(pkg) / "manifest.json").read_text())["T"])
    except (OSError, ValueError, KeyError):
        return None


def measure_package(pkg: Path, P: str, real: str) -> dict:
    """Measure the package in ``pkg`` on the host and, if installed, for ARM."""
    pkg = Path(pkg).resolve()        # the compilers run in a temporary folder
    cc = find_compiler()
    targets = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "host").mkdir()
        host = _target(cc, "", [], pkg, P, real, work / "host")
        host["target"] = f"{platform.machine()} (host, {Path(cc).name})"
        recs = sorted((pkg / "conformance").glob("*.csv"),
                      key=lambda r: (r.name != "fault-free.csv", r.name))   # a clean run first
        host["timing"] = bench(pkg, P, real, recs[0], work=work) if recs else None
        targets.append(host)
        label, extra = ARM[real]
        arm_cc = shutil.which(ARM_CC)
        cross = None
        if arm_cc:
            (work / "arm").mkdir()
            t = _target(arm_cc, "arm-none-eabi-", extra, pkg, P, real, work / "arm")
            t["target"] = label
            t["timing"] = None
            qemu = shutil.which(QEMU)
            if qemu and recs:
                t["emulated"] = instructions_per_sample(pkg, P, real, recs[0], work / "arm",
                                                        arm_cc, extra, qemu)
            else:
                t["emulated"] = {"skipped": QEMU_MISSING if not qemu else "no recording"}
            targets.append(t)
            cross = _run([arm_cc, "--version"]).splitlines()[0]
        else:
            targets.append({"target": label, "skipped": ARM_MISSING})
    libm = sorted({s for t in targets for s in t.get("undefined", [])})
    return {"machine": _machine(), "compiler": _run([cc, "--version"]).splitlines()[0],
            "T_s": _period(pkg),
            "cross_compiler": cross, "targets": targets, "libm": libm,
            "state_type": f"{P}_fdd_state",
            "bench_command": f"build/{P}_replay --bench {BENCH_REPEATS} "
                             f"conformance/{recs[0].name if recs else 'RECORDING.csv'}"}
