"""The README's Python block runs as printed, and its comments' values are what it computes."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_readme_python_block_runs_and_says_what_it_computes(tmp_path, monkeypatch):
    text = (REPO / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)          # noqa: S102  (the README's own code)
    res, d, run = ns["res"], ns["d"], ns["run"]
    assert (res["diagnosis"], res["signature"]) == ("lvdt", {"FS": [1, 1, 0], "BM": [1, 1, 0]})
    assert d.diagnosis == "lvdt" and d.estimates.shape[0] > 0
    assert d.flags.shape[0] == d.estimates.shape[0]
    assert run.x.shape == (50001, 3, 5)
    # the README's comments state these values
    assert "('lvdt', {'FS': [1, 1, 0], 'BM': [1, 1, 0]})" in block
    assert "(50001, 3, 5)" in block
