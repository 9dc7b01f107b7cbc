"""A night move to move: ``plan NEXT --from PLAN_DIR`` starts where the last plan
ended, ``--to fold`` plans every positioner to its fold; the folder carries the
scenario as planned, so ``export`` re-verifies against it."""
from __future__ import annotations

import json

import numpy as np
from conftest import SCENARIOS

from planner import load_scenario, verify
from planner.cli import main
from planner.io.export import read_commands


def test_plan_from_a_previous_plan_back_to_the_fold(tmp_path):
    first, back = tmp_path / "first", tmp_path / "back"
    c7 = str(SCENARIOS / "contention-7.json")
    assert main(["plan", c7, "--out", str(first), "-q"]) == 0
    assert main(["plan", c7, "--from", str(first), "--to", "fold", "--out", str(back),
                 "-q"]) == 0
    ended = read_commands(first / "commands.csv")
    table = read_commands(back / "commands.csv")
    planned = load_scenario(back / "scenario.json")
    np.testing.assert_allclose(planned.start, ended.q_deg[ended.offsets[1:] - 1], atol=1e-6)
    assert verify(planned, table).ok
    last = table.q_deg[table.offsets[1:] - 1]
    np.testing.assert_allclose(last[:, 1], planned.positioners.fold_beta, atol=1e-6)
    assert json.loads((back / "report.json").read_text())["complete"]
    assert main(["export", str(back), "--format", "csv", "-o", str(tmp_path / "b.csv"),
                 "-q"]) == 0


def test_from_a_plan_of_other_positioners_is_refused_in_one_line(tmp_path, capsys):
    first = tmp_path / "first"
    assert main(["plan", str(SCENARIOS / "swap-2.json"), "--out", str(first), "-q"]) == 0
    code = main(["plan", str(SCENARIOS / "contention-7.json"), "--from", str(first),
                 "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "commands.csv" in err and "positioner 2" in err
    assert not (tmp_path / "x").exists()


def test_reverse_writes_the_way_back_to_the_fold_beside_the_plan(tmp_path):
    out = tmp_path / "plan"
    c7 = str(SCENARIOS / "contention-7.json")
    assert main(["plan", c7, "--reverse", "--out", str(out), "-q"]) == 0
    there = read_commands(out / "commands.csv")
    back = read_commands(out / "reverse" / "commands.csv")
    home = load_scenario(out / "reverse" / "scenario.json")
    np.testing.assert_allclose(home.start, there.q_deg[there.offsets[1:] - 1], atol=1e-6)
    assert verify(home, back).ok
    np.testing.assert_allclose(back.q_deg[back.offsets[1:] - 1][:, 1],
                               home.positioners.fold_beta, atol=1e-6)
    assert main(["export", str(out / "reverse"), "--format", "csv",
                 "-o", str(tmp_path / "back.csv"), "-q"]) == 0
    assert main(["export", str(out), "--format", "csv", "-o", str(tmp_path / "there.csv"),
                 "-q"]) == 0
