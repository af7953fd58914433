"""The generated/ contract: deterministic output, staleness detection, the manifest, the runtime's
refusal of edited files, the build cache, and the files a wheel ships."""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import casadi
import pytest

from modelgen.cli import emit_models, resolve_models
from modelgen.models import MODELS, TRUTH_MODELS, get_model
from runtime.contract import build, loader
from runtime.errors import BuildError, CompilerNotFoundError, StaleGeneratedError

pytestmark = pytest.mark.codegen

ALL_MODELS = sorted([*MODELS, *TRUTH_MODELS])


# -- determinism -----------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", ["0", "1", "random"])
def test_generate_check_passes_under_any_hash_seed(cli, seed):
    """The committed generated/ is current, and emission does not depend on hash()/set order."""
    proc = cli(["generate", "--check"], PYTHONHASHSEED=seed)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "up to date" in proc.stdout


def test_emit_in_process_is_repeatable(repo):
    first = emit_models(*resolve_models(None))
    second = emit_models(*resolve_models(None))
    assert first == second
    assert list(first) == sorted(first)
    assert {rel.split("/", 1)[0] for rel in first} == set(ALL_MODELS)
    # and equal to the committed files, byte for byte
    for rel, text in first.items():
        assert (repo / "generated" / rel).read_bytes() == text.encode("utf-8"), rel
    for text in first.values():
        assert str(repo) not in text, "an absolute path leaked into the generated output"


# -- staleness -------------------------------------------------------------------------------------

def _check(cli, out: Path) -> subprocess.CompletedProcess:
    return cli(["generate", "--check", "--out", str(out)])


def _reported(proc, kind: str) -> list[str]:
    """The lines of ``--check`` output that report a file of this kind (missing, stale, extra)."""
    return [line for line in proc.stdout.splitlines() if line.startswith(f"{kind}:")]


def test_check_of_an_unchanged_copy_passes(cli, generated_copy):
    proc = _check(cli, generated_copy)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not any(_reported(proc, kind) for kind in ("missing", "stale", "extra"))


def test_check_names_a_stale_file(cli, generated_copy):
    target = generated_copy / "eha" / "eha_casadi.c"
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    proc = _check(cli, generated_copy)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert _reported(proc, "stale") == [f"stale:   {target}"], proc.stdout
    assert _reported(proc, "missing") == _reported(proc, "extra") == [], proc.stdout
    assert "ehafdd generate" in proc.stdout


def test_check_names_a_missing_file(cli, generated_copy):
    target = generated_copy / "eha_truth" / "manifest.json"
    target.unlink()
    proc = _check(cli, generated_copy)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert _reported(proc, "missing") == [f"missing: {target}"], proc.stdout
    assert _reported(proc, "stale") == _reported(proc, "extra") == [], proc.stdout


def test_check_names_an_extra_file(cli, generated_copy):
    extra = generated_copy / "eha_linear" / "notes.txt"
    extra.write_text("hand-made\n")
    proc = _check(cli, generated_copy)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert _reported(proc, "extra") == [f"extra:   {extra}"], proc.stdout
    assert _reported(proc, "stale") == _reported(proc, "missing") == [], proc.stdout


# -- the manifest ----------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ALL_MODELS)
def test_manifest_hashes_match_the_files(repo, model):
    folder = repo / "generated" / model
    manifest = json.loads((folder / "manifest.json").read_text())
    on_disk = sorted(p.name for p in folder.iterdir() if p.is_file() and p.name != "manifest.json")
    assert sorted(manifest["files"]) == on_disk
    for name, digest in manifest["files"].items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    assert manifest["model"] == model


def _pinned_casadi(repo) -> str:
    text = (repo / "pyproject.toml").read_text()
    found = re.findall(r'"casadi==([^"]+)"', text)
    assert len(found) == 1, "casadi must be pinned exactly in pyproject.toml"
    return found[0]


@pytest.mark.parametrize("model", sorted(MODELS))
def test_manifest_describes_the_spec(repo, model):
    spec = get_model(model)
    manifest = json.loads((repo / "generated" / model / "manifest.json").read_text())
    assert manifest["dims"] == {"n_x": spec.n_x, "n_w": len(spec.input_states),
                                "n_u": len(spec.inputs), "n_y": len(spec.measurements),
                                "n_p": len(spec.constants), "n_est": len(spec.bank)}
    assert manifest["dims"]["n_x"] == 5 and manifest["dims"]["n_y"] == 2
    assert [s["name"] for s in manifest["states"]] == ["x", "v", "Pm", "Ksd", "beta"]
    assert [s["scale"] for s in manifest["states"]] == [q.scale for q in spec.estimator_states]
    assert [c["name"] for c in manifest["constants"]] == [c.name for c in spec.constants]
    assert [c["value"] for c in manifest["constants"]] == [c.value for c in spec.constants]
    bank = {e["name"]: (tuple(e["measurements"]), tuple(e["measurement_indices"]),
                        tuple(e["sensors"])) for e in manifest["bank"]}
    assert bank == {"E1": (("x", "pm"), (0, 1), ("lvdt", "pressure")),
                    "E2": (("x",), (0,), ("lvdt",)),
                    "E3": (("pm",), (1,), ("pressure",))}
    assert manifest["T"] == spec.T == 10e-6
    assert manifest["tools"]["casadi"] == casadi.__version__ == _pinned_casadi(repo)
    # the bank entry point the loader binds exists in the C, with the manifest's arity
    sig = manifest["functions"]["bank_run"]
    src = (repo / "generated" / model / f"{model}_bank.c").read_text()
    assert f"int {sig['symbol']}(" in src and len(sig["args"]) == 15


def test_truth_manifest_records_its_tools(repo):
    manifest = json.loads((repo / "generated" / "eha_truth" / "manifest.json").read_text())
    assert manifest["tools"]["casadi"] == _pinned_casadi(repo)
    assert [s["column"] for s in manifest["sensors"]] == ["x", "pm", "i_c"]


# -- the runtime refuses edited files --------------------------------------------------------------

def test_runtime_refuses_an_edited_generated_file(generated_copy, monkeypatch):
    monkeypatch.setenv("EHAFDD_GENERATED_DIR", str(generated_copy))
    assert loader.load_manifest("eha")["model"] == "eha"      # the copy as it is: accepted
    target = generated_copy / "eha" / "eha_bank.c"
    target.write_text(target.read_text().replace("#define NX 5", "#define NX 6"))
    with pytest.raises(StaleGeneratedError) as err:
        loader.load_manifest("eha")
    assert "ehafdd generate" in str(err.value) and "eha_bank.c" in str(err.value)
    # the other models are untouched and still load; an unverified read still works
    assert loader.load_manifest("eha_linear")["model"] == "eha_linear"
    assert loader.load_manifest("eha", verify=False)["model"] == "eha"


def test_runtime_refuses_a_missing_generated_file(generated_copy, monkeypatch):
    monkeypatch.setenv("EHAFDD_GENERATED_DIR", str(generated_copy))
    (generated_copy / "eha" / "eha.h").unlink()
    with pytest.raises(StaleGeneratedError) as err:
        loader.load_manifest("eha")
    assert "eha.h" in str(err.value) and "ehafdd generate" in str(err.value)


# -- the build cache -------------------------------------------------------------------------------

@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("EHAFDD_CACHE_DIR", str(d))
    return d


class CompileSpy:
    """Counts compiler invocations (``-shared`` on the command line) made by runtime.contract.build."""

    def __init__(self, monkeypatch):
        self.compiles = 0
        real = subprocess.run

        def spy(cmd, *args, **kwargs):
            if "-shared" in cmd:
                self.compiles += 1
            return real(cmd, *args, **kwargs)

        monkeypatch.setattr(build.subprocess, "run", spy)


def test_build_cache_reuses_and_repairs(needs_cc, cache, monkeypatch):
    spy = CompileSpy(monkeypatch)
    lib = loader.library_path("eha")
    assert lib.parent == cache
    assert re.fullmatch(r"libeha-[0-9a-f]{12}\.so", lib.name), lib.name
    assert build.cached_library_ok(lib) and spy.compiles == 1
    mtime = lib.stat().st_mtime_ns
    # the second build is a cache hit: same path, no compile, file untouched
    assert loader.library_path("eha") == lib
    assert spy.compiles == 1 and lib.stat().st_mtime_ns == mtime
    # a corrupted entry (same size, bytes overwritten) is detected and rebuilt in place
    good = lib.read_bytes()
    lib.write_bytes(good[:4096] + b"\0" * 4096 + good[8192:])
    assert not build.cached_library_ok(lib)
    assert loader.library_path("eha") == lib
    assert spy.compiles == 2 and build.cached_library_ok(lib)
    assert lib.read_bytes() != good[:4096] + b"\0" * 4096 + good[8192:]
    # a missing sidecar also means "not ok"
    lib.with_name(lib.name + ".sha256").unlink()
    assert not build.cached_library_ok(lib)
    assert loader.library_path("eha") == lib and spy.compiles == 3
    # no temporary files are left behind, and the rebuilt library loads and has the entry point
    assert sorted(p.name for p in cache.iterdir()) == [lib.name, lib.name + ".sha256"]
    assert hasattr(ctypes.CDLL(str(lib)), "eha_bank_run")


def test_build_key_depends_on_sources_command_and_compiler(tmp_path):
    src = tmp_path / "m"
    src.mkdir()
    (src / "a.c").write_text("int a(void) { return 1; }\n")
    (src / "a.h").write_text("int a(void);\n")
    deps = sorted(src.iterdir())
    key = build.build_key(deps, ["cc", "-O2"], "cc 1.0")
    assert re.fullmatch(r"[0-9a-f]{64}", key)
    assert build.build_key(deps, ["cc", "-O2"], "cc 1.0") == key
    assert build.build_key(deps, ["cc", "-O3"], "cc 1.0") != key
    assert build.build_key(deps, ["cc", "-O2"], "cc 1.1") != key
    (src / "a.h").write_text("int a(void); \n")
    assert build.build_key(deps, ["cc", "-O2"], "cc 1.0") != key


def test_missing_compiler_is_named(repo, cache, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(CompilerNotFoundError) as err:
        build.build_library("eha", repo / "generated" / "eha", ["eha_bank.c"])
    msg = str(err.value)
    assert "/nonexistent/cc" in msg and "CC" in msg
    assert isinstance(err.value, BuildError)
    assert not cache.exists() or not any(cache.iterdir())


def test_failed_compile_reports_command_and_output(tmp_path, cache, monkeypatch):
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fake compiler 1.0'\n"
                    "case \"$1\" in --version) exit 0;; esac\n"
                    "echo 'error: this compiler refuses' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    src = tmp_path / "src"
    src.mkdir()
    (src / "m.c").write_text("int m(void) { return 0; }\n")
    with pytest.raises(BuildError) as err:
        build.build_library("m", src, ["m.c"])
    msg = str(err.value)
    assert "exit 3" in msg and str(fake) in msg and "this compiler refuses" in msg
    assert not isinstance(err.value, CompilerNotFoundError)
    assert not any(cache.iterdir()), "a failed build left files in the cache"


# -- packaging -------------------------------------------------------------------------------------

def _setuptools_version() -> tuple[int, ...]:
    import setuptools
    return tuple(int(p) for p in re.findall(r"\d+", setuptools.__version__)[:2])


def _wheel_command(src: Path, out: Path) -> list[str]:
    """An offline wheel build with the tools this environment has, or a skip saying what lacks."""
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("packaging test: setuptools is not installed in the test environment")
    has_bdist_wheel = importlib.util.find_spec("wheel") is not None or _setuptools_version() >= (70, 1)
    if not has_bdist_wheel:
        import setuptools
        pytest.skip(f"packaging test: setuptools {setuptools.__version__} has no bdist_wheel "
                    "without the 'wheel' package, so no offline wheel build (pip wheel "
                    "--no-build-isolation or python -m build --no-isolation) is possible here; "
                    "install 'wheel' or setuptools>=70.1 in the test environment")
    if importlib.util.find_spec("pip") is not None:
        return [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                "--no-index", "--wheel-dir", str(out), str(src)]
    if importlib.util.find_spec("build") is not None:
        return [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out),
                str(src)]
    pytest.skip("packaging test: neither pip nor build is installed in the test environment")


@pytest.mark.slow
def test_wheel_ships_generated_sources_and_configs(repo, tmp_path):
    src = tmp_path / "src"                  # build from a copy: no build/ or egg-info in the repo
    shutil.copytree(repo, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "out", "*.egg-info", "__pycache__", "tests",
        ".pytest_cache"))
    out = tmp_path / "dist"
    proc = subprocess.run(_wheel_command(src, out), capture_output=True, text=True, timeout=600,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    wheels = sorted(out.glob("ehafdd-*.whl"))
    assert len(wheels) == 1, sorted(p.name for p in out.iterdir())
    with zipfile.ZipFile(wheels[0]) as whl:
        names = set(whl.namelist())
        for required in ("generated/eha/eha_bank.c", "generated/eha/manifest.json",
                         "generated/eha_truth/manifest.json", "modelgen/models/configs/eha.toml",
                         "ehafdd-0.1.0.data/data/share/ehafdd/paper/paper.toml"):
            assert required in names, f"{required} is not in {wheels[0].name}"
        # every file each shipped manifest lists is in the wheel, unchanged
        for model in ALL_MODELS:
            manifest = json.loads(whl.read(f"generated/{model}/manifest.json"))
            for name, digest in manifest["files"].items():
                data = whl.read(f"generated/{model}/{name}")
                assert hashlib.sha256(data).hexdigest() == digest, f"{model}/{name}"
        assert "generated/__init__.py" in names and "modelgen/models/configs/eha_linear.toml" in names
