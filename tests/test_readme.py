"""The README's examples run as written: every shell block outside the Quickstart in a
fresh folder, every Python block saved as a script and run in a fresh interpreter."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _blocks(language: str) -> list[str]:
    body = re.sub(r"## Quickstart.*?(?=\n## )", "", README, flags=re.S)   # CI runs those
    return re.findall(rf"```{language}\n(.*?)```", body, re.S)


def _folder(tmp_path: Path) -> Path:
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    return tmp_path


def test_the_readme_is_a_user_document():
    assert len(README.encode()) <= 16_000
    assert _blocks("bash") and _blocks("python")


@pytest.mark.parametrize("block", _blocks("bash"), ids=lambda b: b.split()[1])
def test_shell_block_runs_as_written(tmp_path, block):
    run = subprocess.run(["bash", "-e", "-c", block], cwd=_folder(tmp_path),
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("block", _blocks("python"), ids=lambda b: f"{len(b)} chars")
def test_python_block_runs_as_a_script(tmp_path, block):
    folder = _folder(tmp_path)
    (folder / "example.py").write_text(block, encoding="utf-8")
    run = subprocess.run([sys.executable, "example.py"], cwd=folder, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    for written in ("moons-60.json", "plan-c7/commands.csv", "plan-c7/manifest.json",
                    "trajectory.yaml", "plans/summary.csv"):
        assert (folder / written).exists(), written
