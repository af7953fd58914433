"""The changed models (eha_current, eha_leakage, eha_chambers, their truth, the float32 builds)
go through the same generator as the paper's: committed, current, deterministic, checked for
staleness; the float builds are plain single-precision C99."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest

from modelgen.cli import emit_models, select_models
from modelgen.emit.codegen import emit, single_precision
from modelgen.models import CHANGED_MODELS, FLOAT_BUILDS, MODELS, TRUTH_MODELS, get_model

NEW = sorted(CHANGED_MODELS)
FLOATS = [f"{m}_f32" for m in FLOAT_BUILDS]


def test_everything_shipped_is_selected_by_default():
    specs, truths, floats = select_models(None)
    assert [s.name for s in specs] == sorted(MODELS) + sorted(CHANGED_MODELS)
    assert [t.name for t in truths] == sorted(TRUTH_MODELS)
    assert [s.name for s in floats] == list(FLOAT_BUILDS)
    assert {"eha_current", "eha_leakage", "eha_chambers"} <= set(CHANGED_MODELS)
    # --precision picks one precision; <model>_f32 names the float build of <model>
    assert [s.name for s in select_models(None, "float")[2]] == list(FLOAT_BUILDS)
    assert select_models(None, "double")[2] == []
    assert [s.name for s in select_models(["eha_current_f32"])[2]] == ["eha_current"]
    assert select_models(["eha_current_f32"])[0] == []


def test_changed_models_are_committed_current_and_deterministic(repo):
    first = emit_models(*select_models(None))
    assert first == emit_models(*select_models(None))
    folders = {rel.split("/", 1)[0] for rel in first}
    assert set(NEW) | set(FLOATS) | {"eha_truth_leakage"} <= folders
    for rel, text in first.items():
        if rel.split("/", 1)[0] in set(NEW) | set(FLOATS) | {"eha_truth_leakage"}:
            assert (repo / "generated" / rel).read_bytes() == text.encode("utf-8"), rel
            assert str(repo) not in text


def test_generate_check_covers_the_new_models(cli):
    proc = cli(["generate", "--check", *[a for m in NEW + FLOATS for a in ("--model", m)]])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for m in NEW + FLOATS + ["eha_truth_leakage"]:
        assert m in proc.stdout


def test_check_names_a_stale_float_file_and_an_extra_folder(cli, generated_copy):
    target = generated_copy / "eha_current_f32" / "eha_current_f32_bank.c"
    target.write_text(target.read_text().replace("#define NX 7", "#define NX 8"))
    (generated_copy / "eha_forgotten").mkdir()
    proc = cli(["generate", "--check", "--out", str(generated_copy)])
    assert proc.returncode == 1
    assert f"stale:   {target}" in proc.stdout
    assert f"extra:   {generated_copy / 'eha_forgotten'}\n" in proc.stdout
    # a float-only check names the stale float file and ignores folders it does not cover
    proc = cli(["generate", "--check", "--precision", "float", "--out", str(generated_copy)])
    assert proc.returncode == 1 and f"stale:   {target}" in proc.stdout
    assert "eha_forgotten" not in proc.stdout


def test_generate_precision_float_writes_only_the_float_builds(cli, tmp_path):
    proc = cli(["generate", "--precision", "float", "--out", str(tmp_path)])
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FLOATS)


def test_manifests_of_the_new_models(repo):
    man = {m: json.loads((repo / "generated" / m / "manifest.json").read_text())
           for m in NEW + FLOATS + ["eha_truth", "eha_truth_leakage"]}
    cur = man["eha_current"]
    assert [i["name"] for i in cur["inputs"]] == ["x_d"]
    assert [s["name"] for s in cur["states"]] == ["x", "v", "Pm", "i_v", "i_0", "Ksd", "beta"]
    assert [(e["name"], e["sensors"]) for e in cur["bank"]] == [
        ("E1", ["lvdt", "pressure"]), ("E2", ["lvdt", "current"]), ("E3", ["pressure", "current"])]
    assert man["eha_truth"]["reference"]["name"] == "x_d"
    leak = man["eha_leakage"]
    assert [s["fault"] for s in leak["states"] if s["kind"] == "parameter"] == [
        "flex_seal", "bulk_modulus", "leakage"]
    assert man["eha_chambers"]["truth"] == leak["truth"] == "eha_truth_leakage"
    assert [s["column"] for s in man["eha_truth_leakage"]["sensors"]] == ["x", "pm", "i_c", "p1", "p2"]
    assert [s["name"] for s in man["eha_truth_leakage"]["scheduled"]] == ["Ksd", "beta", "C_leak"]
    for f in FLOATS:
        m = man[f]
        assert m["precision"] == "float32" and m["variant_of"] == f[:-4] and m["model"] == f
        assert all("double" not in t for _, t in m["functions"]["bank_run"]["args"])
        assert m["functions"]["bank_run"]["symbol"] == f"{f}_bank_run"
        # the double build is untouched: same dims, names and bank
        base = json.loads((repo / "generated" / f[:-4] / "manifest.json").read_text())
        assert "precision" not in base
        for key in ("dims", "states", "measurements", "inputs", "bank", "state_layout"):
            assert m[key] == base[key], key


def test_single_precision_rewrite():
    src = ("/* keep 1.5 and sqrt( in comments */\n"
           "static double f(double x) { double a = 1.2570000000000001e-01; a = 2.*x;\n"
           "  a = sqrt(fmax(a, 0.)) + fabs(x) + casadi_fmax(x, 1e300) + 3e-5 + .5 + 1e-320;\n"
           "  memcpy(dst, src, NW * sizeof(double)); memcpy(z, y, sizeof z); return a; }\n")
    out = single_precision(src)
    assert out.startswith("/* keep 1.5 and sqrt( in comments */\n")
    body = out.split("*/", 1)[1]
    assert "double" not in body
    for want in ("float a = 1.2570000000000001e-01f;", "a = 2.f*x;", "sqrtf(fmaxf(a, 0.f))",
                 "fabsf(x)", "casadi_fmax(x, 3.40282347e+38f)", "3e-5f", ".5f", "1.17549435e-38f",
                 "copy_real(dst, src, NW)", "copy_real(z, y, sizeof z / sizeof z[0])"):
        assert want in body, want
    # identifiers that contain digits or e are left alone
    assert single_precision("a1e5 = x2;") == "a1e5 = x2;"


def test_float_sources_are_plain_single_precision_c99(repo, cc, tmp_path):
    """<math.h> only, no allocation or I/O, and not one implicit float->double promotion: the
    compiler is asked to reject any (-Wdouble-promotion -Wfloat-conversion -Werror)."""
    for f in FLOATS:
        folder = repo / "generated" / f
        for src in folder.glob("*.[ch]"):
            text = src.read_text()
            includes = re.findall(r'#include\s+([<"][^>"]+[>"])', text)
            assert {i for i in includes if i.startswith("<")} <= {"<math.h>"}, (src.name, includes)
            code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
            for banned in ("malloc", "calloc", "realloc", "free(", "printf", "double", "memcpy"):
                assert banned not in code, (src.name, banned)
        obj = tmp_path / f"{f}.o"
        proc = subprocess.run([cc, "-std=c99", "-pedantic", "-O2", "-Wall", "-Wextra",
                               "-Wno-unused-parameter", "-Wdouble-promotion",
                               "-Wfloat-conversion", "-Werror", "-c", str(folder / f"{f}_bank.c"),
                               "-I", str(folder), "-o", str(obj)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        nm = shutil.which("nm")
        if nm:
            undefined = set(subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True,
                                           timeout=60).stdout.split()) - {"U"}
            assert undefined <= {"sqrtf", "fmaxf", "fminf", "fabsf"}, undefined


def test_float_build_of_a_model_is_its_double_build_in_float(repo):
    """Same functions and names, only the type and the prefix differ."""
    files = emit(get_model("eha"), "float")
    assert sorted(files) == ["eha_f32/eha_f32.h", "eha_f32/eha_f32_bank.c",
                             "eha_f32/eha_f32_casadi.c", "eha_f32/manifest.json"]
    double = (repo / "generated" / "eha" / "eha_bank.c").read_text()
    steps = sorted(set(re.findall(r"eha_(e\d_step_m\d+)\(", double)))
    single = files["eha_f32/eha_f32_bank.c"]
    assert steps and steps == sorted(set(re.findall(r"eha_f32_(e\d_step_m\d+)\(", single)))
    with pytest.raises(ValueError, match="^precision: expected one of double, float"):
        emit(get_model("eha"), "half")
