"""Late starts: the lag check finds real counterexamples, and a plan made robust to
starts up to S late stays clear under random delays up to S (an independent check:
the delayed table through the ordinary verifier)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS

from planner import PlanSettings, load_scenario, plan, verify
from planner.cli import main
from planner.io.export import write_commands
from planner.pipeline.late_starts import LateStartSettings
from planner.skew import delayed, verify_skew


@pytest.fixture(scope="module")
def moons():
    scenario = load_scenario(SCENARIOS / "moons-0100.json")
    return scenario, plan(scenario)


def _amax(scenario, table):
    return scenario.positioners.amax[np.argsort(scenario.positioners.ids)][
        np.argsort(np.argsort(table.ids))]


def test_a_lag_the_check_reports_is_a_collision_of_the_delayed_table(moons):
    scenario, result = moons
    skew = verify_skew(scenario, result.table, 0.5)
    assert not skew.ok
    v = skew.violations[0]
    rows = result.table.rows_of(np.array([v.positioner, v.other]))
    delays = np.zeros(result.table.n)
    delays[rows[1] if v.lag_s > 0 else rows[0]] = abs(v.lag_s)
    late = verify(scenario, delayed(result.table, delays, _amax(scenario, result.table)))
    assert {(x.positioner, x.other) for x in late.violations if x.kind == "collision"} == \
        {(v.positioner, v.other)}


def test_a_robust_plan_stays_clear_under_random_late_starts(moons, tmp_path):
    scenario, _ = moons
    skew = 0.1
    result = plan(scenario, PlanSettings(late_starts=LateStartSettings(skew_s=skew)))
    assert result.table is not None and result.attempts[-1].strategy == "late-starts"
    assert verify_skew(scenario, result.table, skew).ok
    rng = np.random.default_rng(7)
    amax = _amax(scenario, result.table)
    for _ in range(12):
        delays = rng.uniform(0.0, skew, result.table.n)
        assert verify(scenario, delayed(result.table, delays, amax)).ok
    path = tmp_path / "commands.csv"
    write_commands(result.table, path)
    assert main(["verify", str(SCENARIOS / "moons-0100.json"), str(path), "--skew-s",
                 str(skew), "-q"]) == 0
    assert main(["verify", str(SCENARIOS / "moons-0100.json"), str(path), "--skew-s",
                 "1.0", "-q"]) == 1
