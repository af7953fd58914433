"""An error in a user's model file reads as one: exit 2, the file, the exception and the user's
part of the traceback (file, line, function, code) -- never the CLI's own frames, never lost."""

from __future__ import annotations

import textwrap

import pytest

from modelgen.errors import ModelSpecError
from modelgen.models import load_model_file
from runtime.cli import main

HELPER = """\
def stiffness(k):
    return 1.0 / k                     # the user's bug: k = 0 below
"""

BUILD_FAILS = """\
from helper_mod import stiffness

def model():
    return stiffness(0)
"""

IMPORT_FAILS = """\
import math
WIDTH = math.sqrt(-1)
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_builder_error_shows_the_users_frames(tmp_path, monkeypatch, capsys):
    _write(tmp_path, "helper_mod.py", HELPER)
    monkeypatch.syspath_prepend(str(tmp_path))
    path = _write(tmp_path, "bad_model.py", BUILD_FAILS)
    with pytest.raises(ModelSpecError) as exc:
        load_model_file(path)
    text = str(exc.value)
    assert text.startswith(f"{path}: building model 'model' raised ZeroDivisionError: float "
                           "division by zero\nTraceback (most recent call last):\n")
    # both of the user's frames, innermost last, with their code; none of modelgen's
    assert f'File "{path}", line 4, in model\n    return stiffness(0)' in text
    assert 'helper_mod.py", line 2, in stiffness\n    return 1.0 / k' in text
    assert text.index("bad_model.py") < text.index("helper_mod.py")
    assert "modelgen" not in text.split("\n", 1)[1]
    # through the CLI: exit 2, the same text after the command's prefix
    assert main(["generate", "--model", str(path), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ehafdd generate: error: ") and "line 4, in model" in err


def test_an_import_error_shows_the_line_that_raised(tmp_path):
    path = _write(tmp_path, "bad_import.py", IMPORT_FAILS)
    with pytest.raises(ModelSpecError) as exc:
        load_model_file(path)
    text = str(exc.value)
    assert text.startswith(f"{path}: importing the model file raised ValueError: math domain "
                           "error\n")
    assert f'File "{path}", line 2, in <module>\n    WIDTH = math.sqrt(-1)' in text
    assert "importlib" not in text and "<frozen" not in text


def test_a_syntax_error_names_its_line(tmp_path):
    path = _write(tmp_path, "typo.py", "def model(:\n    pass\n")
    with pytest.raises(ModelSpecError, match=r"typo\.py, line 1: syntax error"):
        load_model_file(path)
