"""``ehafdd export``: the C99 package of the on-line FDD against the runtime's own diagnosis.

Each package is exported and built once per module (make with -std=c99 -Wall -Wextra -Werror
-pedantic, plus -Wdouble-promotion for float; CMake the same), then its replay tool runs the
paper's recordings and recordings of the other fault modes, simulated here with the runtime's
study code.  The reference is the runtime's replay (what ``ehafdd diagnose`` runs: numpy flag
evaluation, DropoutTracker, ExcitationMonitor, verdict) -- an independent implementation of the
same rules: diagnosis, signature, first alarm and every flag rise/fall sample must agree exactly,
the final estimates within 1e-12 relative (double) or 1e-4 (float).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from runtime.engine.bank import Bank
from runtime.export import export_package
from runtime.export.conformance import runtime_outputs
from runtime.export.measure import ARM_CC, stack_of
from runtime.io.scenario import load_scenario, parse_scenario
from runtime.studies.study import simulate
from runtime.engine.truth import Truth

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "examples" / "paper"
RTOL = {"double": 1e-12, "float": 1e-4}
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]

# other fault modes (scenario dicts as in a TOML), beside the paper's five
EHA_MODES = [
    {"name": "lvdt-stuck", "fault": [{"target": "lvdt", "mode": "stuck", "start_s": 0.2}]},
    {"name": "pressure-drift", "fault": [{"target": "pressure", "mode": "drift",
                                          "value": 2e7, "start_s": 0.2}]},
    {"name": "lvdt-dropout", "fault": [{"target": "lvdt", "mode": "dropout", "start_s": 0.2,
                                        "end_s": 0.3}]},
    {"name": "lvdt-bias", "fault": [{"target": "lvdt", "mode": "bias", "value": 2e-4,
                                     "start_s": 0.2}]},
]
CURRENT_MODES = [
    {"name": "fault-free"},
    {"name": "current-zero", "fault": [{"target": "current", "mode": "zero", "start_s": 0.3}]},
    {"name": "lvdt-zero", "fault": [{"target": "lvdt", "mode": "zero", "start_s": 0.15}]},
    {"name": "bulk-modulus-step", "fault": [{"target": "bulk_modulus", "mode": "step",
                                             "scale": 1 / 7, "start_s": 0.15}]},
]


def _cmd(cmd, cwd=None, timeout=300):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _simulate(bank: Bank, scenario, path: Path) -> tuple[Path, float | None]:
    simulate(scenario, bank, Truth(bank.manifest["truth"]), path)
    return path, scenario.fault_start_s


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, needs_cc):
    """name -> (csv, fault start) for eha (paper + other modes + edited) and eha_current."""
    root = tmp_path_factory.mktemp("recordings")
    out = {"eha": {}, "eha_current": {}}
    bank = Bank("eha")
    for toml in sorted(p for p in PAPER.glob("*.toml") if p.name != "paper.toml"):
        sc = load_scenario(toml)
        out["eha"][sc.name] = _simulate(bank, sc, root / f"eha-{sc.name}.csv")
    for i, case in enumerate(EHA_MODES):
        sc = parse_scenario(dict(case, duration_s=0.5, seed=20 + i, model="eha"))
        out["eha"][sc.name] = _simulate(bank, sc, root / f"eha-{sc.name}.csv")
    # edited recordings: scattered missing samples (no dropout), and two sensors dropping out
    base = out["eha"]["fault-free"][0]
    lines = base.read_text().splitlines()
    rng = np.random.default_rng(7)
    scattered = [lines[0]]
    for i, ln in enumerate(lines[1:]):
        f = ln.split(",")
        if rng.random() < 0.02:
            f[2 + int(rng.integers(0, 2))] = ""          # x or pm missing for one sample
        if 30000 <= i < 30500:                           # 5 ms gaps of x: shorter than dropout
            f[2] = "nan"
        scattered.append(",".join(f))
    (root / "eha-scattered.csv").write_text("\n".join(scattered) + "\n")
    out["eha"]["scattered"] = (root / "eha-scattered.csv", None)
    both = [lines[0]] + [",".join(f[:2] + ["", ""]) if 20000 <= i < 22000 else ln
                         for i, (ln, f) in enumerate((ln, ln.split(",")) for ln in lines[1:])]
    (root / "eha-two-dropouts.csv").write_text("\n".join(both) + "\n")
    out["eha"]["two-dropouts"] = (root / "eha-two-dropouts.csv", 0.2)
    # an absurd LVDT spike (1e11 m for 0.5 ms): bad values, missing samples
    spike = [lines[0]] + [",".join(f[:2] + ["1e11"] + f[3:]) if 20000 <= i < 20050 else ln
                          for i, (ln, f) in enumerate((ln, ln.split(",")) for ln in lines[1:])]
    (root / "eha-x-spike.csv").write_text("\n".join(spike) + "\n")
    out["eha"]["x-spike"] = (root / "eha-x-spike.csv", 0.2)
    cbank = Bank("eha_current")
    for i, case in enumerate(CURRENT_MODES):
        sc = parse_scenario(dict(case, duration_s=0.5, seed=40 + i, model="eha_current"))
        out["eha_current"][sc.name] = _simulate(cbank, sc, root / f"cur-{sc.name}.csv")
    return out


PACKAGES = {"eha": ("eha", "double"), "eha_f32": ("eha", "float"),
            "eha_current": ("eha_current", "double")}


@pytest.fixture(scope="module")
def packages(tmp_path_factory, needs_cc):
    """prefix -> exported package folder (without conformance data: the C side's own tests),
    built with make (the strict flags)."""
    root = tmp_path_factory.mktemp("packages")
    out = {}
    for prefix, (model, precision) in PACKAGES.items():
        pkg = root / prefix
        export_package(pkg, model, precision, conformance=False, measure=False)
        _cmd(["make", "-s", f"CC={needs_cc}"], cwd=pkg)
        out[prefix] = pkg
    return out


@pytest.fixture(scope="module")
def conformance_packages(tmp_path_factory, needs_cc):
    """prefix -> exported package folder with its conformance recordings and the runtime's
    expected outputs, built with make."""
    root = tmp_path_factory.mktemp("conformance")
    out = {}
    for prefix, (model, precision) in PACKAGES.items():
        pkg = root / prefix
        export_package(pkg, model, precision, measure=(prefix == "eha"))
        _cmd(["make", "-s", f"CC={needs_cc}"], cwd=pkg)
        out[prefix] = pkg
    return out


def _replay(pkg: Path, prefix: str, csv: Path, start: float | None) -> dict:
    args = [str(pkg / "build" / f"{prefix}_replay"), str(csv)]
    if start is not None:
        args += ["--fault-start", repr(start)]
    return json.loads(_cmd(args))


def _compare(c: dict, res: dict, start: float | None, precision: str, flag_names: list[str]):
    """The replay tool's JSON against the runtime's outputs (``runtime_outputs``)."""
    assert c["diagnosis"] == res["diagnosis"]
    assert c["flag_diagnosis"] == res["flag_diagnosis"]
    assert c["signature"] == res["signature"]
    assert c["final_flags"] == res["final_flags"]
    assert c["first_alarm"] == res["first_alarm"]
    assert c["invalid_estimators"] == res["invalid_estimators"]
    assert c["filter_status"] == {e: h["status"] for e, h in res["filter_health"].items()}
    changes = [(k, flag_names.index(n), v) for k, n, v in c["flag_changes"]]
    assert changes == res["flag_changes"]
    for key in ("first_alarm_at_s", "first_flag_at_s", "diagnosis_settled_at_s"):
        assert (c[key] is None) == (res[key] is None), key
        if c[key] is not None:
            assert c[key] == pytest.approx(res[key], rel=0, abs=1e-12), key

    def rel(at):
        return None if start is None or at is None or at < start else at - start
    for key, at in (("detection_time_s", res["first_flag_at_s"]),
                    ("isolation_time_s", res["diagnosis_settled_at_s"])):
        want = rel(at)
        assert (c[key] is None) == (want is None), key
        if want is not None:
            assert c[key] == pytest.approx(want, rel=0, abs=1e-12), key
    for e, per in res["estimates"].items():
        for f, v in per.items():
            got = c["estimates"][e][f]
            if v is None or not np.isfinite(v):
                assert got is None
            else:
                assert abs(got - v) <= RTOL[precision] * abs(v), (e, f, got, v)


CASES = [("eha", n) for n in ("fault-free", "lvdt-failure", "pressure-failure",
                               "flex-seal-fault", "bulk-modulus-fault", "lvdt-stuck",
                               "pressure-drift", "lvdt-dropout", "lvdt-bias", "scattered",
                               "two-dropouts", "x-spike")]
CASES += [("eha_f32", n) for n in ("fault-free", "lvdt-failure", "pressure-failure",
                                   "flex-seal-fault", "bulk-modulus-fault", "lvdt-dropout",
                                   "x-spike")]
CASES += [("eha_current", n) for n in ("fault-free", "current-zero", "lvdt-zero",
                                       "bulk-modulus-step")]


@pytest.mark.codegen
@pytest.mark.parametrize("prefix,case", CASES)
def test_replay_matches_runtime(prefix, case, packages, recordings):
    model, precision = PACKAGES[prefix]
    csv, start = recordings[model][case]
    bank = Bank(prefix)
    res = runtime_outputs(bank, csv)
    c = _replay(packages[prefix], prefix, csv, start)
    names = json.loads((packages[prefix] / "export.json").read_text())["flag_names"]
    _compare(c, res, start, precision, names)
    assert c["samples"] == res["n_samples"]


@pytest.mark.codegen
def test_replays_diagnose_the_faults(packages, recordings):
    """The agreement above is not between two wrong answers: the verdicts are the expected."""
    want = {"fault-free": "none", "lvdt-failure": "lvdt", "pressure-failure": "pressure",
            "flex-seal-fault": "flex_seal", "bulk-modulus-fault": "bulk_modulus",
            "lvdt-stuck": "lvdt", "lvdt-dropout": "lvdt", "two-dropouts": "unknown",
            "scattered": "none"}
    got = {n: _replay(packages["eha"], "eha", *recordings["eha"][n])["diagnosis"] for n in want}
    assert got == want
    cur = _replay(packages["eha_current"], "eha_current",
                  *recordings["eha_current"]["current-zero"])
    assert cur["diagnosis"] == "current"
    # an absurd LVDT spike (1e11 m, outside the declared +-0.14 m) is 50 missing samples, not a
    # kick that kills E2 (the conformance case divergence-recovery kills and recovers it)
    spike = _replay(packages["eha"], "eha", *recordings["eha"]["x-spike"])
    assert spike["invalid_estimators"] == [] and spike["diagnosis"] == "none"
    assert spike["sensor_channels"]["x"]["rejected_samples"] == 50
    scattered = _replay(packages["eha"], "eha", *recordings["eha"]["scattered"])
    assert scattered["sensor_channels"]["x"]["missing_samples"] > 500
    assert scattered["sensor_channels"]["x"]["dropout"] is False


@pytest.mark.codegen
def test_cli_diagnose_agrees(packages, recordings, cli, tmp_path):
    """Tie it to the command line: ``ehafdd diagnose``'s result.json against the replay tool."""
    csv, start = recordings["eha"]["lvdt-failure"]
    proc = cli(["diagnose", str(csv), "--out", str(tmp_path / "d"), "--no-figures"])
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "d" / "result.json").read_text())
    c = _replay(packages["eha"], "eha", csv, start)
    for key in ("diagnosis", "signature", "first_alarm", "first_alarm_at_s", "first_flag_at_s",
                "diagnosis_settled_at_s"):
        assert c[key] == res[key], key
    for e, per in res["estimates"].items():
        for f, v in per.items():
            assert c["estimates"][e][f] == pytest.approx(v, rel=1e-12)


@pytest.mark.codegen
def test_make_check_passes_and_can_fail(conformance_packages, needs_cc, tmp_path):
    for pkg in conformance_packages.values():
        out = _cmd(["make", "-s", f"CC={needs_cc}", "check"], cwd=pkg)
        assert "agree with the ehafdd runtime" in out
        n = len(list((pkg / "conformance").glob("*.expected")))
        assert n >= 12 and out.count("\nok ") + out.startswith("ok ") == n, out
    bad = tmp_path / "bad"
    shutil.copytree(conformance_packages["eha"], bad)
    exp = bad / "conformance" / "lvdt-zero.expected"
    text = exp.read_text()
    first = re.search(r"^(\d+) (\d+) 1$", text, re.M)
    exp.write_text(text.replace(first.group(0), f"{int(first.group(1)) + 1} {first.group(2)} 1"))
    proc = subprocess.run(["make", "-s", f"CC={needs_cc}", "check"], cwd=bad,
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "FAIL flag change" in proc.stdout


@pytest.mark.codegen
def test_cmake_builds_and_checks(conformance_packages, tmp_path):
    if not shutil.which("cmake"):
        pytest.skip("cmake not found: install it (Debian/Ubuntu: apt-get install cmake) to test "
                    "the packages' CMakeLists.txt")
    for prefix, pkg in conformance_packages.items():
        b = tmp_path / prefix
        _cmd(["cmake", "-S", str(pkg), "-B", str(b), "-DCMAKE_BUILD_TYPE=Release"])
        out = _cmd(["cmake", "--build", str(b), "--", "VERBOSE=1"])
        assert "-Werror" in out and "-pedantic" in out and "-std=c99" in out
        assert ("-Wdouble-promotion" in out) == prefix.endswith("_f32")
        out = _cmd(["ctest", "--test-dir", str(b), "--output-on-failure"])
        assert "100% tests passed" in out


@pytest.mark.codegen
@pytest.mark.parametrize("prefix", sorted(PACKAGES))
def test_arm_cross_compiles(prefix, packages, tmp_path):
    if not shutil.which(ARM_CC):
        pytest.skip("arm-none-eabi-gcc not found: install it (Debian/Ubuntu: apt-get install "
                    "gcc-arm-none-eabi) to cross-compile the exported library")
    real = PACKAGES[prefix][1]
    cpu = (["-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-Wdouble-promotion"] if real == "float"
           else ["-mcpu=cortex-m7", "-mfpu=fpv5-d16"])
    pkg = packages[prefix]
    obj = tmp_path / "fdd.o"
    _cmd([ARM_CC, "-O2", *STRICT, "-mthumb", "-mfloat-abi=hard", *cpu, "-I", str(pkg / "src"),
          "-c", str(pkg / "src" / f"{prefix}_fdd.c"), "-o", str(obj)])
    undefined = set(_cmd(["arm-none-eabi-nm", "-u", str(obj)]).split()) - {"U"}
    math = {s for s in undefined if not s.startswith("__aeabi") and s not in ("memcpy", "memset")}
    assert math <= {"sqrt", "sqrtf", "fabs", "fabsf", "fminf", "fmaxf", "fmin", "fmax"}, math
    assert not {"malloc", "free", "printf", "fopen", "calloc"} & undefined


@pytest.mark.codegen
def test_library_needs_no_allocation_or_io(packages):
    """The object make built (strict flags): only sqrt-class libm and memcpy/memset."""
    for prefix, pkg in packages.items():
        obj = pkg / "build" / f"{prefix}_fdd.o"
        undefined = set(_cmd(["nm", "-u", str(obj)]).split()) - {"U"}
        assert undefined <= {"sqrt", "sqrtf", "fminf", "fmaxf", "memcpy", "memset"}, undefined
        assert ("sqrtf" in undefined) == prefix.endswith("_f32")


@pytest.mark.codegen
def test_readme_has_measured_sizes(conformance_packages):
    """(Measured on the package with its conformance recordings: the timing replays one.)"""
    text = (conformance_packages["eha"] / "README.md").read_text()
    meas = json.loads((conformance_packages["eha"] / "export.json").read_text())["measurements"]
    host = meas["targets"][0]
    assert host["text"] > 10_000 and host["state_bytes"] > 8 * 3 * 45
    assert 100 < host["stack_step"] < 65536
    # (a sanity bound only: the two timings share a noisy machine; the ratio is a bench row)
    assert host["timing"]["fdd_ns_per_sample"] > host["timing"]["bank_ns_per_sample"] * 0.5
    assert f"| {host['text']} | {host['data']} | {host['bss']} | {host['state_bytes']} |" in text
    arm = meas["targets"][1]
    if shutil.which(ARM_CC):
        assert arm["text"] > 5_000 and "Cortex-M7" in arm["target"]
        emulated = arm["emulated"]
        if shutil.which("qemu-arm"):       # the time per step: instructions counted by QEMU
            n = emulated["instructions_per_sample"]
            assert 1_000 < n < 10_000          # measured 3,093 at the paper's 10 us
            assert f"| {n:,.0f} | {emulated['cycles_per_sample']:,} (CPI 1.5) |" in text
        else:
            assert "apt-get install qemu-user" in emulated["skipped"]
    else:
        assert "apt-get install gcc-arm-none-eabi" in arm["skipped"] and "skipped" in text


def test_export_is_deterministic(tmp_path, needs_cc):
    a = export_package(tmp_path / "a", "eha_current", conformance=False, measure=False)
    export_package(tmp_path / "b", "eha_current", conformance=False, measure=False)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    assert Path("src/eha_current_fdd.c") in files and Path("Makefile") in files
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert a["diagnosis_names"][:2] == ["none", "unknown"]
    assert "current" in a["diagnosis_names"]
    src = (tmp_path / "a" / "src" / "eha_current_fdd.c").read_text()
    assert "@" not in re.sub(r"/\*.*?\*/", "", src, flags=re.S)
    assert "malloc" not in src


def test_source_folder_exports_the_same(tmp_path):
    """--source DIR (a generated folder, e.g. a model variant) gives the same package."""
    from runtime.contract.loader import generated_dir
    export_package(tmp_path / "a", "eha", conformance=False, measure=False)
    export_package(tmp_path / "b", source_dir=generated_dir() / "eha", conformance=False,
                   measure=False)
    for f in ("src/eha_fdd.c", "src/eha_fdd.h", "src/eha_bank.c", "Makefile"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    with pytest.raises(Exception, match="manifest.json"):
        export_package(tmp_path / "c", source_dir=tmp_path, conformance=False, measure=False)


def test_stack_of_follows_the_deepest_chain():
    ci = ('node: { title: "f" label: "f\\nx.c:1\\n32 bytes (static)" }\n'
          'node: { title: "g" label: "g\\nx.c:2\\n100 bytes (static)" }\n'
          'node: { title: "h" label: "h\\nx.c:3\\n8 bytes (static)" }\n'
          'node: { title: "__indirect_call" label: "Indirect Call Placeholder" }\n'
          'node: { title: "k" label: "k\\nx.c:4\\n500 bytes (static)" }\n'
          'edge: { sourcename: "f" targetname: "g" }\n'
          'edge: { sourcename: "f" targetname: "h" }\n'
          'edge: { sourcename: "h" targetname: "__indirect_call" }\n')
    assert stack_of(ci, "f") == 32 + 8 + 500      # f -> h -> (indirect) k
    assert stack_of(ci, "g") == 100
    assert stack_of(ci, "nope") is None


def test_cli_errors(cli, tmp_path):
    bad = cli(["export", "--model", "no_such_model", "--out", str(tmp_path / "x")])
    assert bad.returncode == 2 and "no_such_model" in bad.stderr and "Traceback" not in bad.stderr
    const = cli(["export", "--constants", "c.toml", "--out", str(tmp_path / "y")])
    assert const.returncode == 2 and "--constants" in const.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text('model = "eha"\n[residuals]\nthreshold = { Ksd = -1 }\n')
    proc = cli(["export", "--config", str(cfg), "--no-conformance", "--no-measure",
                "--out", str(tmp_path / "z")])
    assert proc.returncode == 2 and "threshold.Ksd" in proc.stderr
    assert not (tmp_path / "z").exists()


@pytest.mark.codegen
def test_docs_example_compiles_and_runs(packages, needs_cc, tmp_path):
    """The C example of docs/deploying-c.md, against the exported eha package, under the strict
    flags."""
    doc = (REPO / "docs" / "deploying-c.md").read_text()
    code = re.search(r"<!-- example: eha -->\n```c\n(.*?)```", doc, re.S).group(1)
    assert len(code.strip().splitlines()) <= 22
    src = tmp_path / "example.c"
    src.write_text(code)
    pkg = packages["eha"]
    _cmd([needs_cc, "-O2", *STRICT, "-I", str(pkg / "src"), str(src),
          str(pkg / "build" / "libeha_fdd.a"), "-lm", "-o", str(tmp_path / "example")])
    out = _cmd([str(tmp_path / "example")])
    assert out.startswith("diagnosis pressure ")      # the missing pm channel is a dropout


@pytest.mark.codegen
def test_bench_hook_reports_the_ratio(needs_cc):
    """``ehafdd bench``'s hook: the ratio is measured (no timing is asserted, only its sense)."""
    from runtime.bench.export import add_export_cost
    res = add_export_cost({"targets": []}, "eha", quick=True)
    cost = res["export_cost"]
    assert res["ratio_export_to_bank"] == cost["ratio_export_to_bank"] > 0.5
    assert cost["fdd_ns_per_sample"] > 0 and cost["bank_ns_per_sample"] > 0
    assert res["targets"][-1]["name"] == "ratio_export_to_bank"
    assert res["targets"][-1]["met"] in (True, False)


@pytest.mark.codegen
def test_export_with_calibrated_constants(needs_cc, tmp_path):
    """``export --constants``: the calibrated variant is exported with its own conformance data
    (the runtime loads the variant's folder), builds, passes make check, and says which
    constants it carries."""
    import hashlib
    import shutil
    import subprocess
    import sys
    src = (REPO / "generated" / "eha" / "manifest.json").read_text()
    values = {c["name"]: c["value"] for c in json.loads(src)["constants"]}
    const = tmp_path / "constants.toml"
    const.write_text('[calibration]\nmodel = "eha"\naccepted = true\n\n'
                     f'[constants.C1g]\nvalue = {values["C1g"] * 1.02!r}\nunit = "m^3/s/A"\n\n'
                     f'[constants.A]\nvalue = {values["A"] * 0.997!r}\nunit = "m^2"\n')
    out = tmp_path / "pkg"
    r = subprocess.run([sys.executable, "-m", "runtime", "export", "--model", "eha",
                        "--constants", str(const), "--out", str(out), "--no-measure"],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    info = json.loads((out / "export.json").read_text())
    assert info["constants_file"]["sha256"] == hashlib.sha256(const.read_bytes()).hexdigest()
    if shutil.which("make"):
        subprocess.run(["make", "-s"], cwd=out, check=True, capture_output=True, timeout=600)
        chk = subprocess.run(["make", "-s", "check"], cwd=out, capture_output=True, text=True,
                             timeout=600)
        assert chk.returncode == 0 and "agree with the ehafdd runtime" in chk.stdout, chk.stdout
