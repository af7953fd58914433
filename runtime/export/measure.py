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
  ``--bench`` on a conformance recording).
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
            targets.append(t)
            cross = _run([arm_cc, "--version"]).splitlines()[0]
        else:
            targets.append({"target": label, "skipped": ARM_MISSING})
    libm = sorted({s for t in targets for s in t.get("undefined", [])})
    return {"machine": _machine(), "compiler": _run([cc, "--version"]).splitlines()[0],
            "cross_compiler": cross, "targets": targets, "libm": libm,
            "state_type": f"{P}_fdd_state",
            "bench_command": f"build/{P}_replay --bench {BENCH_REPEATS} "
                             f"conformance/{recs[0].name if recs else 'RECORDING.csv'}"}
