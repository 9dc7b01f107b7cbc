"""Completeness seeking: a field predicted incomplete becomes predicted complete by
a target swap; fields it cannot fix are reported; no target is ever dropped."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner import SettingsError, load_scenario
from planner.cli import main
from planner.feasibility.completeness import predict
from planner.feasibility.seek import seek
from planner.io.scenario_file import write_scenario
from planner.model.generate import PRESETS, positioners_for
from planner.model.scenario import Fiducials, Scenario, Targets


def crossed() -> Scenario:
    """A's target lies where B's arm ends up near it and vice versa: the end arms
    repel (feasible, but the field's equilibrium is off); swapped they do not."""
    preset = PRESETS["moons"]
    pos = positioners_for(preset, np.array([[0.0, 0.0], [25.0, 0.0]]))
    return Scenario("crossed", preset.robot, pos, np.array([[90.0, 180.0], [270.0, 180.0]]),
                    Targets(np.arange(2), np.array([[10.0, 2.0], [5.0, 8.0]]),
                            np.array([1.0, 2.0]), np.full((2, 2), np.nan)),
                    Fiducials(np.empty((0, 2)), np.empty(0)))


def test_swap_makes_the_crossed_case_complete():
    s = crossed()
    assert not predict(s).complete
    r = seek(s)
    assert r.complete and not r.before.complete
    assert [c.kind for c in r.changes if c.kind != "lambda3"] == ["swap"]
    t = r.scenario.targets
    np.testing.assert_array_equal(t.xy, [[5.0, 8.0], [10.0, 2.0]])
    np.testing.assert_array_equal(t.priority, [2.0, 1.0])  # priorities travel with targets
    assert predict(r.scenario).complete


def test_unfixable_neighbourhoods_are_reported_and_no_target_dropped():
    s = load_scenario(SCENARIOS / "moons-batch1-0052.json")
    r = seek(s)
    assert not r.complete and r.after.incomplete  # says which it could not fix
    assert r.to_json()["unresolved"]
    assert r.scenario.targets.m == s.targets.m
    before = {tuple(xy) for xy in s.targets.xy}
    assert {tuple(xy) for xy in r.scenario.targets.xy} == before


def test_seek_refuses_an_infeasible_assignment():
    s = crossed()
    bad = Scenario(**{**s.__dict__, "targets": Targets(np.arange(2),
                                                       np.array([[40.0, 0.0], [5.0, 8.0]]),
                                                       np.ones(2), np.full((2, 2), np.nan))})
    with pytest.raises(SettingsError, match="infeasible"):
        seek(bad)


def test_cli_seek_writes_scenario_and_changes(tmp_path, capsys):
    src = tmp_path / "crossed.json"
    write_scenario(crossed(), src)
    out = tmp_path / "fixed.json"
    assert main(["seek", str(src), "--out", str(out)]) == 0
    doc = json.loads(out.with_suffix(".changes.json").read_text())
    assert doc["complete_predicted"] is True and doc["incomplete_before"] == 2
    assert any(c["kind"] == "swap" and c["positioners"] == [0, 1] for c in doc["changes"])
    assert predict(load_scenario(out)).complete
    assert "swap" in capsys.readouterr().out


def test_cli_seek_unfixable_exits_1(tmp_path):
    out = tmp_path / "s.json"
    assert main(["seek", str(SCENARIOS / "moons-batch1-0052.json"), "--out", str(out), "-q"]) == 1
    assert json.loads(out.with_suffix(".changes.json").read_text())["unresolved"]
