"""The README's quickstart runs as written and its assertions hold (so its numbers are checked)."""
from __future__ import annotations

import pathlib
import re

from conftest import require_opencl

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def test_quickstart_runs_and_checks_itself(capsys):
    require_opencl()
    text = README.read_text()
    section = text[text.index("## Quickstart"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert code.count("assert ") >= 2
    exec(compile(code, "README.md quickstart", "exec"), {})
    assert "Plan: auto" in capsys.readouterr().out
