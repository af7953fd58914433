"""The exported C FDD's own rules (docs/failure-behaviour.md), independent of the runtime's
replay: the state size,
the sanitizer fuzz (``tools/<m>_fuzz.c``: hostile samples, then recovery without init, then a
clean run), saturating counters under UBSan, the isolation and sequence monitors against a
Python reference on random flag histories, and the replay tool's reading of recordings.

The reference of the isolation with dead estimators and of the faults in sequence is the
runtime's own :func:`runtime.fdi.sequence.sequence` and :func:`runtime.fdi.diagnosis.isolate`
(an independent implementation of the same rules), and the isolation once more as written
out here (``spec_isolate``).
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import runtime.fdi.sequence as seqmod
from runtime.engine.bank import Bank
from runtime.engine.truth import Truth
from runtime.export import export_package
from runtime.export.conformance import runtime_outputs
from runtime.export.package import ambiguous_sets, diagnosis_names
from runtime.fdi.diagnosis import UNKNOWN, dmatrix_from_manifest, isolate
from runtime.io.scenario import parse_scenario
from runtime.studies.study import simulate

HERE = Path(__file__).resolve().parent
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]
MODELS = {"eha": "double", "eha_f32": "float"}
STATE_LIMIT = 16 * 1024     # the eha double state in at most 16 kB


def _run(cmd, cwd=None, ok=True, timeout=600, stdin=None):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, input=stdin)
    if ok:
        assert proc.returncode == 0, f"{' '.join(map(str, cmd))}:\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def pkgs(tmp_path_factory, needs_cc):
    """prefix -> package folder (no conformance data, not measured), built with make."""
    root = tmp_path_factory.mktemp("cpkgs")
    out = {}
    for prefix, real in MODELS.items():
        pkg = root / prefix
        export_package(pkg, "eha", real, conformance=False, measure=False)
        _run(["make", "-s", f"CC={needs_cc}"], cwd=pkg)
        out[prefix] = pkg
    return out


@pytest.fixture(scope="module")
def clean_csv(tmp_path_factory, needs_cc):
    """A fault-free recording of 0.3 s (the paper's command)."""
    bank = Bank("eha")
    sc = parse_scenario({"name": "clean", "duration_s": 0.3, "seed": 5, "model": "eha"}, "test")
    path = tmp_path_factory.mktemp("clean") / "clean.csv"
    simulate(sc, bank, Truth(bank.manifest["truth"]), path)
    return path


def _macros(prefix: str) -> list[str]:
    pu = prefix.upper()
    return [f'-DFDD_HEADER="{prefix}_fdd.h"', f"-DFDD(x)={prefix}_fdd_##x",
            f"-DFDD_REAL={prefix}_real", f"-DFDD_NU_={pu}_FDD_NU", f"-DFDD_NY_={pu}_FDD_NY",
            f"-DFDD_NCHAN_={pu}_FDD_NCHAN", f"-DFDD_NFLAGS_={pu}_FDD_NFLAGS",
            f"-DFDD_STUCK_N_={pu}_FDD_STUCK_N", f"-D{pu}_FDD_TEST_HOOKS"]


def _driver(cc, pkg: Path, prefix: str, source: str, out: Path, extra=()) -> Path:
    _run([cc, *STRICT, *extra, "-I", pkg / "src", *_macros(prefix), HERE / "c" / source,
          pkg / "src" / f"{prefix}_fdd.c", "-lm", "-o", out])
    return out


@pytest.mark.codegen
def test_state_size(pkgs, needs_cc, tmp_path):
    sizes = {}
    for prefix, pkg in pkgs.items():
        src = tmp_path / f"{prefix}.c"
        src.write_text(f'#include <stdio.h>\n#include "{prefix}_fdd.h"\n'
                       f'int main(void) {{ printf("%lu\\n", (unsigned long)sizeof({prefix}_fdd_state));'
                       " return 0; }\n")
        _run([needs_cc, *STRICT, "-I", pkg / "src", src, "-o", tmp_path / prefix])
        sizes[prefix] = int(_run([tmp_path / prefix]).stdout)
    assert sizes["eha"] <= STATE_LIMIT, sizes
    assert sizes["eha_f32"] < sizes["eha"]
    header = (pkgs["eha"] / "src" / "eha_fdd.h").read_text()
    assert "exc_buf" not in header          # R2: no excitation window buffer


CLANG = next((c for c in ["clang"] + [f"clang-{v}" for v in range(20, 10, -1)] if shutil.which(c)),
             None)


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(MODELS))
def test_builds_with_clang(prefix, pkgs, clean_csv, tmp_path):
    """The library and its tools compile with clang under the package's own -Werror flags (GCC's
    unroll pragma is GCC's only: clang errs where it cannot unroll a loop), and the clang build
    diagnoses a recording as the GCC build does."""
    if CLANG is None:
        pytest.skip("clang not installed (Debian/Ubuntu: apt-get install clang)")
    pkg = tmp_path / prefix
    shutil.copytree(pkgs[prefix], pkg)
    _run(["make", "-s", "clean"], cwd=pkg)
    _run(["make", "-s", f"CC={CLANG}"], cwd=pkg)
    got = json.loads(_run([pkg / "build" / f"{prefix}_replay", clean_csv]).stdout)
    want = json.loads(_run([pkgs[prefix] / "build" / f"{prefix}_replay", clean_csv]).stdout)
    assert got["diagnosis"] == want["diagnosis"] == "none"
    assert got["flag_changes"] == want["flag_changes"]


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(MODELS))
def test_sanitizer_fuzz(prefix, pkgs, clean_csv, needs_cc):
    """10^5 hostile samples under ASan+UBSan with every output checked at every step, then the
    clean recording without init (the excitation is back), then after init (none)."""
    proc = _run(["make", "-s", f"CC={needs_cc}", "fuzz", f"FUZZ_RECORDING={clean_csv}",
                 "FUZZ_STEPS=100000"], cwd=pkgs[prefix], ok=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "runtime error" not in proc.stderr and "AddressSanitizer" not in proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["failures"] == 0 and res["steps"] == 100000
    assert res["after_fuzz"]["held"] == 0                 # the excitation came back
    assert res["after_fuzz"]["excited_samples_gained"] > res["clean_samples"] // 2
    assert res["after_init"]["diagnosis"] == "none" and res["after_init"]["reason"] == 0


@pytest.mark.codegen
def test_fuzz_recovers_without_init(pkgs, clean_csv, needs_cc):
    """After the fuzz (its last samples poison every covariance), a clean recording without
    init: every estimator recovers (R6, inside the generated bank loop) and the flags read no
    fault again."""
    layout = json.loads((pkgs["eha"] / "manifest.json").read_text())["state_layout"]
    if "recover_n" not in layout:
        pytest.skip("the generated bank has no recovery yet (manifest state_layout lacks "
                    "recover_n); the exported FDD fills it when present")
    proc = _run(["make", "-s", f"CC={needs_cc}", "fuzz", f"FUZZ_RECORDING={clean_csv}"],
                cwd=pkgs["eha"])
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["died_during_fuzz"] == 1          # the fuzz poisons every covariance at its end
    assert res["after_fuzz"]["all_live"] == 1 and res["after_fuzz"]["recoveries"] > 0
    # the filters are back and their flags say no fault (the fuzz's NaN stretches are shorter
    # than the dropout time, so nothing else is left standing from it)
    assert res["after_fuzz"]["flag_diagnosis"] == "none"
    assert (res["after_fuzz"]["diagnosis"], res["after_fuzz"]["reason"]) == ("none", 0)


@pytest.mark.codegen
def test_fuzz_catches_a_poisoned_excitation(pkgs, clean_csv, needs_cc, tmp_path):
    """The fuzz is not vacuous: let a NaN input reach the excitation sums (no hold) and it
    fails."""
    bad = tmp_path / "mutant"
    shutil.copytree(pkgs["eha"], bad)
    shutil.rmtree(bad / "build", ignore_errors=True)
    src = bad / "src" / "eha_fdd.c"
    text = src.read_text()
    hold = "    if (v == v) s->exc_last[j] = v;\n    else v = s->exc_last[j];\n"
    assert hold in text
    src.write_text(text.replace(hold, "    s->exc_last[j] = v;\n"))
    proc = _run(["make", "-s", f"CC={needs_cc}", "fuzz", f"FUZZ_RECORDING={clean_csv}"],
                cwd=bad, ok=False)
    assert proc.returncode != 0 and "does not recover from NaN/Inf inputs" in proc.stdout


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(MODELS))
def test_counters_saturate_under_ubsan(prefix, pkgs, needs_cc, tmp_path):
    exe = _driver(needs_cc, pkgs[prefix], prefix, "counters.c", tmp_path / "counters",
                  ["-fsanitize=undefined", "-fno-sanitize-recover=all", "-g"])
    proc = _run([exe])
    assert proc.stdout.startswith("ok k 9223372036854775807"), proc.stdout
    assert "runtime error" not in proc.stderr
    header = (pkgs[prefix] / "src" / f"{prefix}_fdd.h").read_text()
    struct = header[header.index("  @REAL@ bank[".replace("@REAL@", "float" if prefix.endswith("f32") else "double")):
                    header.index(f"}} {prefix}_fdd_state;")]
    code = re.sub(r"/\*.*?\*/", "", struct, flags=re.S)
    assert not re.search(r"(?<!long )\blong (?!long)", code)   # no plain long (32-bit) counter


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(MODELS))
def test_the_bank_counter_wraps_before_a_float_stops_counting(prefix, pkgs, needs_cc, tmp_path):
    """Hours at 100 kHz: the bank's carried sample counter (a float in the float build, exact
    to 2^24 = 168 s) is kept in [K, 2K) by the FDD, so the positive-definiteness schedule, the
    warm-up after a recovery and the flags go on as before."""
    pkg = pkgs[prefix]
    info = json.loads((pkg / "export.json").read_text())
    lay = json.loads((pkg / "manifest.json").read_text())["state_layout"]
    K = info["bank_counter_wrap"]
    assert K % json.loads((pkg / "manifest.json").read_text())[
        "positive_definite_test_every_samples"] == 0 and 2 * K < 2 ** 24
    pu = prefix.upper()
    exe = _driver(needs_cc, pkg, prefix, "wrap.c", tmp_path / "wrap",
                  ["-fsanitize=undefined", "-fno-sanitize-recover=all", f"-DOFF_K_={lay['k']}",
                   f"-DK_WRAP_={K}", f"-DSTATE_LEN_={lay['length']}",
                   f"-DFDD_NEST_={pu}_FDD_NEST"])
    out = _run([exe]).stdout
    assert out.startswith("ok k "), out
    assert K <= float(out.split()[2]) < K + 20


# -- R4/R5 against the Python reference ----------------------------------------------------------

def spec_isolate(dm, sig, dead: int) -> str:
    """R4: the paper's logic with every estimator live; else the faults whose rows equal the
    flags on the live columns and touch every dead estimator (exactly one, else unknown)."""
    sig = np.asarray(sig, dtype=bool)
    if not dead:
        return isolate(dm, sig)
    n_e = len(dm.estimators)
    est = np.arange(dm.matrix.shape[1]) % n_e
    live_col = ~np.array([(dead >> e) & 1 for e in est], dtype=bool)
    rows = dm.matrix.astype(bool)
    cands = [f for i, f in enumerate(dm.faults)
             if np.array_equal(rows[i][live_col], sig[live_col])
             and all(rows[i][est == e].any() for e in range(n_e) if dead >> e & 1)]
    return cands[0] if len(cands) == 1 else UNKNOWN


def _history(dm, rng, n_settle: int, n_seg: int):
    """Random piecewise-constant flag histories: rows, unions of rows, random bits, none; now
    and then dead estimators (their flags 0, as gated)."""
    rows = dm.matrix.astype(int)
    n_f, n_c = rows.shape
    n_e = len(dm.estimators)
    segs = []
    for _ in range(n_seg):
        kind = rng.integers(0, 6)
        if kind == 0:
            sig = np.zeros(n_c, dtype=int)
        elif kind in (1, 2):
            sig = rows[rng.integers(0, n_f)].copy()
        elif kind == 3:
            sig = rows[rng.integers(0, n_f)] | rows[rng.integers(0, n_f)]
        else:
            sig = rng.integers(0, 2, n_c)
        dead = int(rng.integers(1, 1 << n_e)) if rng.random() < 0.2 else 0
        sig = sig * np.array([0 if dead >> (j % n_e) & 1 else 1 for j in range(n_c)])
        length = int(rng.choice([1, n_settle // 2, n_settle - 1, n_settle, n_settle + 3,
                                 3 * n_settle]))
        segs.append((max(1, length), dead, sig))
    return segs


@pytest.mark.codegen
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sequence_matches_the_python_reference(seed, pkgs, needs_cc, tmp_path):
    pkg = pkgs["eha"]
    manifest = json.loads((pkg / "manifest.json").read_text())
    info = json.loads((pkg / "export.json").read_text())
    n_settle = info["settle_samples"]
    dm = dmatrix_from_manifest(manifest)
    names = diagnosis_names(manifest)
    n_e = len(dm.estimators)
    rng = np.random.default_rng(seed)
    segs = _history(dm, rng, n_settle, 120)
    exe = _driver(needs_cc, pkg, "eha", "sequence.c", tmp_path / "seq")
    text = "".join(f"{n} {d} {' '.join(map(str, s))}\n" for n, d, s in segs)
    out = _run([exe], stdin=text).stdout.splitlines()
    # the reference: the runtime's own sequence() and isolation with the dead estimators
    flags = np.concatenate([np.tile(s, (n, 1)) for n, d, s in segs]).astype(bool)
    dead = np.concatenate([np.tile([(d >> e) & 1 for e in range(n_e)], (n, 1))
                           for n, d, s in segs]).astype(bool)
    t = np.arange(len(flags), dtype=float)
    ref = seqmod.sequence(dm, t, flags, n_settle, dead=dead)
    for _, d, s in segs:          # the runtime's isolation is the one written out here
        vec = np.array([(d >> e) & 1 for e in range(n_e)], dtype=bool)
        assert isolate(dm, s, vec if d else None) == spec_isolate(dm, s, d)
    cands = [int(ln.split()[1]) for ln in out if ln.startswith("cand ")]
    want = [names.index(isolate(dm, s, np.array([(d >> e) & 1 for e in range(n_e)], dtype=bool)
                                if d else None)) for _, d, s in segs]
    assert cands == want
    i = out.index(next(ln for ln in out if ln.startswith("diagnoses ")))
    got = [tuple(int(v) for v in ln.split()) for ln in out[i + 1:i + 1 + int(out[i].split()[1])]]
    exp = [(names.index(d["fault"]), int(d["start_s"]), int(d["settled_at_s"]),
            -1 if d["cleared_at_s"] is None else int(d["cleared_at_s"])) for d in ref["diagnoses"]]
    assert got == exp[:info["max_diagnoses"]]
    final = out[-1].split()
    text_c = (names[int(final[1])] if len(final) <= 3
              else "+".join(names[int(c)] for c in final[2:]))
    assert text_c == ref["diagnosis"]


def test_ambiguity_table_of_the_eha_matrix():
    """{flex_seal, bulk_modulus} and {lvdt, pressure} both give FS 111 / BM 111."""
    from runtime.contract.loader import load_manifest
    dm = dmatrix_from_manifest(load_manifest("eha", verify=False))
    amb = ambiguous_sets(dm.matrix)
    bit = {f: 1 << i for i, f in enumerate(dm.faults)}
    assert amb[bit["flex_seal"] | bit["bulk_modulus"]] == 1
    assert amb[bit["lvdt"] | bit["pressure"]] == 1
    assert amb[bit["lvdt"]] == 0 and amb[0] == 0


# -- the replay tool's reading of recordings -----------------------------------------------------

def _replay(pkg: Path, csv: Path, ok=True):
    model = json.loads((pkg / "export.json").read_text())["generated"]
    return _run([pkg / "build" / f"{model}_replay", csv], ok=ok)


@pytest.mark.codegen
def test_replay_reads_headers_as_the_runtime(pkgs, clean_csv, tmp_path):
    pkg = pkgs["eha"]
    plain = json.loads(_replay(pkg, clean_csv).stdout)
    lines = clean_csv.read_text().splitlines()
    header = ",".join(f' "{h}" ' for h in lines[0].split(","))
    for name, data in {"bom-crlf": ("\ufeff" + header + "\r\n" + "\r\n".join(lines[1:]) + "\r\n"),
                       "cr": (header + "\r" + "\r".join(lines[1:]) + "\r")}.items():
        f = tmp_path / f"{name}.csv"
        f.write_bytes(data.encode("utf-8"))
        got = json.loads(_replay(pkg, f).stdout)
        assert got == plain, name
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([lines[0] + ",x"] + [ln + ",0" for ln in lines[1:100]]) + "\n")
    proc = _replay(pkg, dup, ok=False)
    assert proc.returncode == 2 and "duplicate column name x" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.codegen
def test_slower_recordings_read_sensor_health_alike(pkgs, tmp_path):
    """At 2 T, LVDT and pressure both lost (reading 0) and a diverged estimator recovering:
    the runtime and the replay tool count stuck runs, noise blocks and recovery the same way
    (in recorded samples), so they name the same sensors."""
    bank = Bank("eha")
    sc = parse_scenario({"name": "lp", "duration_s": 0.5, "seed": 5, "model": "eha", "fault": [
        {"target": "lvdt", "mode": "zero", "start_s": 0.15},
        {"target": "pressure", "mode": "zero", "start_s": 0.15}]}, "lp")
    full = tmp_path / "lp.csv"
    simulate(sc, bank, Truth(bank.manifest["truth"]), full)
    lines = full.read_text().splitlines()
    slow = tmp_path / "lp2.csv"
    slow.write_text("\n".join([lines[0]] + lines[1::2]) + "\n")
    got = json.loads(_replay(pkgs["eha"], slow).stdout)
    res = runtime_outputs(bank, slow)
    assert got["diagnosis"] == res["diagnosis"] == "lvdt+pressure"
    assert {c: v["stuck"] for c, v in got["sensor_channels"].items()} == \
        {c: v["stuck"] for c, v in res["sensor_channels"].items()} == \
        {"i_c": False, "x": True, "pm": True}


@pytest.mark.codegen
def test_replay_honours_the_time_column(pkgs, clean_csv, tmp_path):
    """A recording at 2 T is resampled as the runtime does (the same flags, verdict and
    estimates as the runtime's replay of it); one at 1.5 T is refused, exit 2, one line."""
    pkg = pkgs["eha"]
    lines = clean_csv.read_text().splitlines()
    slow = tmp_path / "slow.csv"
    slow.write_text("\n".join([lines[0]] + lines[1::2]) + "\n")
    got = json.loads(_replay(pkg, slow).stdout)
    res = runtime_outputs(Bank("eha"), slow)
    assert got["model_steps_per_sample"] == 2
    assert got["samples"] == res["n_samples"] == 2 * (len(lines[1::2]) - 1) + 1
    assert got["diagnosis"] == res["diagnosis"]
    for e, per in res["estimates"].items():
        for f, v in per.items():
            assert got["estimates"][e][f] == pytest.approx(v, rel=1e-12)
    t = [float(ln.split(",")[0]) for ln in lines[1:]]
    odd = tmp_path / "odd.csv"
    odd.write_text("\n".join([lines[0]] + [",".join([repr(1.5 * t[i])] + ln.split(",")[1:])
                                           for i, ln in enumerate(lines[1:2000])]) + "\n")
    proc = _replay(pkg, odd, ok=False)
    assert proc.returncode == 2 and "not an integer multiple" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(MODELS))
def test_replay_counts_rejected_samples(prefix, pkgs, clean_csv, tmp_path):
    """+-Inf, a value beyond FLT_MAX (infinite in the float build, out of range in double) and
    one beyond the LVDT's range are missing samples, counted; NaN is missing, not rejected."""
    pkg = pkgs[prefix]
    lines = clean_csv.read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    rows[100][1] = "inf"
    rows[200][1] = "-inf"
    rows[300][1] = "nan"
    rows[400][2] = "1e39"
    rows[500][2] = "0.5"                  # 0.5 m: beyond the LVDT's +-0.14 m
    f = tmp_path / "bad.csv"
    f.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    got = json.loads(_replay(pkg, f).stdout)
    ch = got["sensor_channels"]["i_c"]
    assert ch["rejected_samples"] == 2 and ch["missing_samples"] == 3
    x = got["sensor_channels"]["x"]
    assert x["rejected_samples"] == 2 and x["missing_samples"] == 2
    assert got["diagnosis"] == "none" and not math.isnan(got["estimates"]["E1"]["flex_seal"])


# -- divergence and recovery, runtime = export -------------------------------------------------

@pytest.mark.codegen
def test_divergence_and_recovery_conform_without_declared_ranges(tmp_path, needs_cc):
    """Within eha's declared ranges nothing in the conformance cases kills a filter (a bad
    value is a missing sample); a model that declares no range lets the absurd values through.
    Exported from such a variant (eha's folder with every range removed), the cases where
    filters die and restart -- the stretch of huge noise, the swapped channels, the 1e30
    input -- agree sample for sample with the runtime (`make check`), recoveries included."""
    from runtime.contract.loader import generated_dir
    src = tmp_path / "eha_no_ranges"
    shutil.copytree(generated_dir() / "eha", src)
    manifest = json.loads((src / "manifest.json").read_text())
    for c in manifest["inputs"] + manifest["measurements"]:
        c["range"] = None
    (src / "manifest.json").write_text(json.dumps(manifest, indent=1))
    pkg = tmp_path / "pkg"
    export_package(pkg, "eha", source_dir=src, measure=False)
    _run(["make", "-s", f"CC={needs_cc}"], cwd=pkg)
    out = _run(["make", "-s", f"CC={needs_cc}", "check"], cwd=pkg).stdout
    n_cases = len(list((pkg / "conformance").glob("*.expected")))
    assert n_cases == 14 and f"{n_cases} recording(s) agree" in out, out
    recoveries = {f.stem: [int(v) for v in next(ln for ln in f.read_text().splitlines()
                                                 if ln.startswith("recoveries ")).split()[1:]]
                  for f in (pkg / "conformance").glob("*.expected")}
    assert recoveries["divergence-recovery"] == [0, 1, 0]      # E2 died in the noise, and is back
    assert sum(recoveries["swapped"]) > 0 and sum(recoveries["bad-samples"]) > 0
    assert all(sum(v) == 0 for k, v in recoveries.items()
               if k in ("fault-free", "flex_seal-step", "lvdt-zero", "sequence"))
