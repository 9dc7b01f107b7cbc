"""The bound around the fixed obstacles: a move that a fiducial forces off its straight
line takes at least the time of the cheapest chain of open joint-space cells, and no
verified table ever moves a positioner faster than that."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import GenerateSettings, generate, plan, verify
from planner.feasibility.static_reach import static_move_times
from planner.model.motion import min_durations
from planner.model.scenario import Fiducials


def _goals(scenario):
    from planner.feasibility.check import check
    end = check(scenario).end_pose
    return np.where(np.isnan(end), scenario.start, end)


def test_a_move_the_fiducials_force_round_raises_the_bound():
    """In this generated field (61 robots, as many fiducials) positioner 23's straight
    move crosses a fiducial; the way round takes far longer than the straight move."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=61, seed=22, fiducials=61))
    goal = _goals(scenario)
    straight = min_durations(scenario.positioners, scenario.start, goal)
    around = static_move_times(scenario, goal)
    row = int(np.flatnonzero(scenario.positioners.ids == 23)[0])
    assert around[row] > straight[row] + 10.0
    assert around.max() > straight.max()
    # rows whose straight moves are clear get no bound of their own
    free = Fiducials(xy=np.zeros((0, 2)), radius=np.zeros(0))
    from dataclasses import replace
    assert not static_move_times(replace(scenario, fiducials=free), goal).any()


@settings(max_examples=3, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(7, 19), seed=st.integers(0, 10_000))
def test_no_verified_table_moves_faster_than_the_bound_around_the_fiducials(n, seed):
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=n, seed=seed, vary=0.05,
                                         fiducials=n))
    result = plan(scenario)
    if result.table is None:
        pytest.skip("no verified table to compare with")
    table = result.table
    assert verify(scenario, table).ok
    ends = table.end_pose(scenario.positioners.ids)
    around = static_move_times(scenario, ends)
    first, last = table.motion_spans()
    rows = table.rows_of(scenario.positioners.ids)
    took = np.nan_to_num(last[rows] - first[rows])
    assert np.all(took >= around - 1e-6), (took, around)
    assert result.bound_s >= result.lower_bound_s
    report = result.report(scenario)
    assert report["static_bound_s"] == round(result.bound_s, 6)


@pytest.mark.slow
def test_a_field_whose_bound_the_fiducials_set_is_planned_within_it():
    """SDSS-V as built, 500 robots, seed 2: positioner 51 must go round a fiducial, for
    longer than any straight move of the field takes; its table honours that bound."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=500, seed=2, fiducials=60))
    result = plan(scenario)
    assert result.table is not None and verify(scenario, result.table).ok
    assert result.bound_s > result.lower_bound_s + 5.0
    ends = result.table.end_pose(scenario.positioners.ids)
    around = static_move_times(scenario, ends)
    first, last = result.table.motion_spans()
    row = int(np.flatnonzero(scenario.positioners.ids == 51)[0])
    took = last[result.table.rows_of(scenario.positioners.ids[[row]])][0] - \
        first[result.table.rows_of(scenario.positioners.ids[[row]])][0]
    assert took >= around[row] > result.lower_bound_s
    assert result.makespan_s <= 1.1 * result.bound_s
