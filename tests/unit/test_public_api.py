"""The public API (:mod:`ehafdd`), the shared layer both sides import, and the one error
hierarchy whose classes carry the command line's exit code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import ehafdd
from ehafdd.errors import EhafddError, InputError

REPO = Path(__file__).resolve().parents[2]


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\n"
                          "print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_every_public_name_resolves_and_is_documented():
    for name in ehafdd.__all__:
        obj = getattr(ehafdd, name)
        assert (obj.__doc__ or "").strip(), f"ehafdd.{name} has no docstring"
    assert set(ehafdd.__all__) <= set(dir(ehafdd))
    with pytest.raises(AttributeError, match="no attribute 'Bnak'"):
        ehafdd.Bnak                                         # noqa: B018


def test_the_public_names_are_the_implementation_objects():
    from modelgen.spec import ModelSpec
    from runtime.engine.bank import Bank
    from runtime.studies.study import run_study
    assert ehafdd.Bank is Bank and ehafdd.ModelSpec is ModelSpec and ehafdd.run_study is run_study


def test_import_is_lazy_and_the_shared_layer_imports_neither_side():
    assert not {"runtime", "modelgen", "casadi"} & _modules_after("import ehafdd")
    assert not {"runtime", "modelgen", "casadi", "numpy"} & _modules_after(
        "import ehafdd.errors, ehafdd.contract, ehafdd.validate, ehafdd.command")
    # a runtime user never loads the model side's CasADi
    assert not {"modelgen", "casadi"} & _modules_after("import ehafdd; ehafdd.Bank")


def test_every_library_error_belongs_to_the_hierarchy_with_its_exit_code():
    from modelgen.analysis.calibration import CalibrationRefused
    from modelgen.errors import GenerateError, ModelSpecError
    from runtime import errors as rt
    usage = [rt.ScenarioError, rt.ConfigError, rt.RecordingError, rt.UnknownModelError,
             ModelSpecError, CalibrationRefused]
    failure = [rt.ManifestError, rt.StaleGeneratedError, rt.BuildError, rt.CompilerNotFoundError,
               GenerateError]
    for cls in usage:
        assert issubclass(cls, EhafddError) and cls.exit_code == 2, cls
    for cls in failure:
        assert issubclass(cls, EhafddError) and cls.exit_code == 1, cls
    # existing callers catching the builtin classes keep working
    assert issubclass(InputError, ValueError) and issubclass(ModelSpecError, ValueError)
    assert issubclass(rt.ManifestError, RuntimeError)


def test_the_cli_exits_with_the_errors_code():
    from runtime.cli import main
    assert main(["study", "/nonexistent/scenario.toml", "--out", "/tmp/x"]) == 2
    assert main(["diagnose", "/nonexistent.csv", "--out", "/tmp/x", "--model", "no_such"]) == 2


def test_the_conventions_are_shared_not_copied():
    from ehafdd import contract
    from modelgen.emit import codegen, manifest
    from modelgen import variant
    from runtime.contract import build, loader
    from runtime.engine import bank
    assert codegen.FLOAT_SUFFIX is bank.FLOAT_SUFFIX is contract.FLOAT_SUFFIX
    assert manifest.FORMAT_VERSION == loader.FORMAT_VERSION == contract.FORMAT_VERSION
    assert variant.cache_root is contract.cache_root
    assert build.cache_dir() == contract.cache_root()


def test_the_shared_validators_word_every_file_alike():
    from ehafdd import validate
    from runtime.errors import ConfigError, ScenarioError
    from runtime.io.config import _number as config_number
    from runtime.io.scenario import _num as scenario_number
    # one wording, each parser's own error class
    for check, cls in ((config_number, ConfigError), (scenario_number, ScenarioError)):
        with pytest.raises(cls, match=r"^f\.toml: a: expected a number, got 'x'$"):
            check("f.toml: a", "x")
        with pytest.raises(cls, match=r"^f\.toml: a: expected a finite number, got inf$"):
            check("f.toml: a", float("inf"))
    with pytest.raises(InputError, match=r"^f: n: expected an integer >= 1, got 0$"):
        validate.integer("f: n", 0, lo=1)
    with pytest.raises(InputError, match=r"^f: n: expected an integer, got 1\.5$"):
        validate.integer("f: n", 1.5)
    with pytest.raises(InputError, match=r"^f: t: expected a table, got 3$"):
        validate.table("f: t", 3)
    with pytest.raises(InputError, match=r"^f: k: unknown key; expected one of a, b$"):
        validate.table("f", {"k": 1}, allowed=("a", "b"))
    assert validate.number("f: x", 2, integer=True) == 2
    with pytest.raises(InputError, match="out of range"):
        validate.number("f: x", 1e301, limit=validate.LIMIT)
    with pytest.raises(InputError, match="expected a number, got True"):
        validate.number("f: x", True)


def test_the_command_is_one_type_on_both_sides():
    from ehafdd import command
    from modelgen.analysis import identifiability
    from runtime.io import scenario
    assert identifiability.Command is scenario.Command is command.Command
    assert identifiability.PAPER_COMMAND is scenario.PAPER_COMMAND is command.PAPER_COMMAND
    c = command.PAPER_COMMAND
    assert (c.offset, c.amplitude, c.omega) == (c.offset_deg, c.amplitude_deg, c.omega_rad_s)


def test_make_bank_runs_a_spec_built_in_python_a_model_file_and_a_name(tmp_path):
    """One call from a model to a running bank: a spec changed in Python runs with its own
    constant (a larger piston area moves the estimates), a model file and a name run too, and
    anything else is refused naming the argument."""
    import numpy as np

    from modelgen.variant import with_constants
    from runtime.errors import ConfigError
    spec = ehafdd.get_model("eha")
    base = ehafdd.make_bank("eha")
    same = ehafdd.make_bank(spec)
    area = spec.constant("A").value
    wider = ehafdd.make_bank(with_constants(spec, {"A": 1.1 * area}))
    i_area = base.p.tolist().index(area)
    assert same.p.tolist() == base.p.tolist()
    assert wider.p[i_area] == pytest.approx(1.1 * base.p[i_area], rel=1e-15)
    n = 2000
    t = np.arange(n) * base.T
    u = (0.05 * np.sin(2 * np.pi * 18 * t))[:, None]
    y = np.zeros((n, 2))
    a, b, c = (bk.run(u, y, keep_P=False) for bk in (base, same, wider))
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)
    ema = ehafdd.make_bank(str(REPO / "examples" / "models" / "ema.py"))
    assert ema.manifest["model_file"]["path"].endswith("ema.py") and ema.T > 0
    with pytest.raises(ConfigError, match="^model: expected a model name, a model file or a "
                                          "ModelSpec; got int"):
        ehafdd.make_bank(3)
