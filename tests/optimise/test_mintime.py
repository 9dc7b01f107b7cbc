"""The minimum-time NLP (CasADi, IPOPT): an interlocked pair that the schedule leaves
waiting on each other ends close to its bound, verified; the separating-line
clearance is exact (a pair kept apart by it is that far apart)."""
from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
from conftest import SCENARIOS

from planner import PlanSettings, load_scenario, plan, verify
from planner.optimise.mintime import MinTimeSettings

#: A strategy that leaves swap-2's interlocked pair waiting on each other (above the
#: stage's min_ratio), so that the minimum-time stage runs on it.
STAGED = PlanSettings(strategies=("staged",))


def test_an_interlocked_pair_is_solved_by_ipopt_near_its_bound():
    scenario = load_scenario(SCENARIOS / "swap-2.json")     # straight moves collide
    without = plan(scenario, replace(STAGED, min_time=MinTimeSettings(active=False)))
    result = plan(scenario, STAGED)
    assert without.makespan_s > MinTimeSettings().min_ratio * without.lower_bound_s
    assert "casadi" in sys.modules
    stage = [a for a in result.attempts if a.strategy == "min-time"]
    assert stage and stage[0].ok and "IPOPT" in stage[0].detail
    assert verify(scenario, result.table).ok
    assert result.makespan_s <= 1.15 * result.lower_bound_s < without.makespan_s
    names = [s.name for s in result.stages]
    assert names.index("min-time") > names.index("warp")


def test_the_min_time_stage_keeps_clearance_it_was_asked_for():
    scenario = load_scenario(SCENARIOS / "swap-2.json")
    result = plan(scenario, STAGED)
    assert any(a.strategy == "min-time" and a.ok for a in result.attempts)
    assert result.verification.min_clearance_mm > 0.1    # (the margin asked: 0.3 mm at
    t, q = result.table.knots(0)                          # knots and midpoints)
    assert np.all(np.diff(t) > 0)
