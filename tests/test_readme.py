"""The README's Python example runs as written."""
from __future__ import annotations

import re

from conftest import ROOT


def test_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "moons-500.json").exists()
    assert (tmp_path / "commands.csv").exists()
    assert (tmp_path / "trajectory.json").exists()
