"""A night planned field to field: each from the last one's end, compared with the fold."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner.cli import main
from planner.io.export import read_commands
from planner.io.scenario_file import load_scenario, write_scenario
from planner.model.generate import GenerateSettings, generate
from planner.pipeline.night import from_fold, plan_night
from planner.verification import verify


def _fields(tmp_path, seeds=(1, 2)):
    paths = []
    for seed in seeds:
        path = tmp_path / f"moons12-s{seed}.json"
        write_scenario(generate(GenerateSettings("moons", 12, seed=seed, start="random")), path)
        paths.append(path)
    return paths


def test_each_field_starts_where_the_last_ended_and_is_compared_with_the_fold(tmp_path):
    scenarios = [load_scenario(p) for p in _fields(tmp_path)]
    night = plan_night(scenarios)
    assert night.planned and len(night.legs) == 2
    first, second = night.legs
    table = first.result.table
    end = table.q_deg[table.offsets[1:] - 1]
    assert np.allclose(second.scenario.start, end)
    assert np.array_equal(second.scenario.targets.index, scenarios[1].targets.index)
    for leg in night.legs:
        assert verify(leg.scenario, leg.result.table).ok
    assert first.via_fold_s is None and second.via_fold_s is not None
    to_fold_s, from_fold_s = second.via_fold_s
    assert second.saved_s == pytest.approx(to_fold_s + from_fold_s
                                           - second.result.table.makespan_s)
    folded = from_fold(scenarios[1])
    assert np.allclose(folded.start[:, 1], folded.positioners.fold_beta)


def test_night_writes_every_field_and_the_summary(tmp_path, capsys):
    paths = _fields(tmp_path)
    out = tmp_path / "night"
    assert main(["night", *map(str, paths), "--out", str(out), "--no-compare", "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["01-moons12-s1", "02-moons12-s2",
                                                     "night.json"]
    summary = json.loads((out / "night.json").read_text())
    assert summary["planned"] is True and summary["saved_s"] == 0.0
    assert [leg["saved_s"] for leg in summary["legs"]] == [None, None]
    second = out / "02-moons12-s2"           # verified against the scenario as planned
    assert verify(load_scenario(second / "scenario.json"),
                  read_commands(second / "commands.csv")).ok


def test_a_field_of_other_positioners_is_refused_in_one_line(tmp_path, capsys):
    paths = _fields(tmp_path, seeds=(1,)) + [SCENARIOS / "swap-2.json"]
    out = tmp_path / "night"
    assert main(["night", *map(str, paths), "--out", str(out), "--no-compare", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "positioner" in err[0] and "planned" in err[0]
    assert not out.exists()
