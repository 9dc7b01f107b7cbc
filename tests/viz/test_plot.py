"""Pictures: plot and animate write images that open, with the expected size and frames."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS

from planner.cli import main
from planner.io.export import read_commands
from planner.io.scenario_file import load_scenario
from planner.viz.plot import clearance_over_time, motion_times

PIL = pytest.importorskip("PIL.Image")
pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    assert main(["plan", str(SCENARIOS / "contention-7.json"), "--out", str(out), "-q"]) == 0
    return out


def test_plot_writes_a_png_of_the_expected_size(plan_dir, tmp_path):
    path = tmp_path / "field.png"
    assert main(["plot", str(SCENARIOS / "contention-7.json"), "--plan", str(plan_dir),
                 "-o", str(path), "--dpi", "50", "-q"]) == 0
    with PIL.open(path) as im:
        assert im.format == "PNG" and im.size == (400, 400)       # 8 x 8 in at 50 dpi
        assert len(set(np.asarray(im.convert("L")).ravel())) > 10  # not blank


def test_plot_without_a_plan_highlights_check_problems(tmp_path):
    path = tmp_path / "swap.png"
    assert main(["plot", str(SCENARIOS / "swap-2.json"), "-o", str(path), "-q"]) == 0
    with PIL.open(path) as im:
        assert im.size == (800, 800)


def test_animate_writes_the_expected_frames(plan_dir, tmp_path):
    path = tmp_path / "motion.gif"
    assert main(["animate", str(SCENARIOS / "contention-7.json"), "--plan", str(plan_dir),
                 "-o", str(path), "--frames", "12", "--dpi", "40", "-q"]) == 0
    with PIL.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 12 and im.size == (320, 400)
    assert not list(tmp_path.glob("*.partial*"))


def test_animate_refuses_a_plan_of_another_scenario(plan_dir, tmp_path, capsys):
    path = tmp_path / "motion.gif"
    assert main(["animate", str(SCENARIOS / "swap-2.json"), "--plan", str(plan_dir),
                 "-o", str(path)]) == 2
    assert "not a plan of scenario 'swap-2'" in capsys.readouterr().err
    assert not path.exists()


def test_clearance_and_motion_times_match_the_table(plan_dir):
    scenario = load_scenario(SCENARIOS / "contention-7.json")
    table = read_commands(plan_dir / "commands.csv")
    times = np.linspace(0, table.makespan_s, 400)
    least, pairs = clearance_over_time(scenario, table, times)
    assert least.shape == (400,) and pairs.shape[0] == 400
    assert least.min() >= 0.0                  # a verified plan does not touch
    first, last = motion_times(scenario, table)
    moved = ~np.isnan(first)
    assert moved.any() and np.all(last[moved] > first[moved])
    assert np.nanmax(last) <= table.makespan_s + 1e-9
