"""Per-positioner retiming: paths kept, waits on positioners that cannot touch
removed, the order kept where they can; the retimed table verifies."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import SCENARIOS, one_at_a_time, strategy_from, three_doc

from planner import load_scenario
from planner.io.export import grid_from_table
from planner.io.scenario_file import scenario_from_json
from planner.model.errors import SettingsError
from planner.model.neighbours import neighbour_graph
from planner.optimise.catchup_qp import CatchUpSettings
from planner.optimise.mintime import MinTimeSettings
from planner.pipeline.plan import plan
from planner.pipeline.result import PlanStatus
from planner.pipeline.settings import PlanSettings
from planner.retime.warp import WarpSettings, build_warp, solve_warp, warp
from planner.verification import verify

OFF = replace(PlanSettings(), warp=WarpSettings(active=False),
              catch_up=CatchUpSettings(active=False), min_time=MinTimeSettings(active=False))


def test_positioners_that_never_meet_move_at_once():
    """Two folded positioners 50 mm apart turning one after the other in the grid
    turn together once retimed: the makespan is one turn, not two."""
    s = scenario_from_json(three_doc())
    g = neighbour_graph(s.positioners, s.fiducials)
    turn = np.linspace(0.0, 90.0, 31)
    q = np.repeat(s.start[None], 61, axis=0)
    q[:31, 0, 0], q[31:, 0, 0] = turn, 90.0
    q[30:, 2, 0] = turn
    result = warp(s.positioners, g, q)
    one = warp(s.positioners, g, q[:31]).makespan_s
    assert result.converged and result.makespan_s == pytest.approx(one, abs=0.03)
    assert verify(s, result.table).ok


@pytest.mark.parametrize("name", ["swap-2", "moons-0100",
                                  pytest.param("moons-batch2-0054", marks=pytest.mark.slow)])
def test_retimed_plans_verify_and_end_where_they_did(name, tmp_path):
    """The retimed table verifies, ends on the grid's last knots and starts on
    the start, and is the table as written: its knots and times are already at
    the file's decimals, so that the file read back verifies too (a segment of
    a few 1 ms ticks turns the file's rounding into accelerations of about 1
    deg/s^2)."""
    from planner.io.export import DECIMALS, read_commands, write_commands
    s = load_scenario(SCENARIOS / f"{name}.json")
    r = plan(s, OFF)
    q = grid_from_table(r.table)[1]
    result = warp(s.positioners, neighbour_graph(s.positioners, s.fiducials), q)
    assert result.converged
    checked = verify(s, result.table)
    assert checked.ok, checked.violations[:3]
    t = result.table
    last = t.offsets[1:] - 1
    np.testing.assert_allclose(t.q_deg[last], q[-1], atol=1e-6)
    np.testing.assert_allclose(t.t_s[last], result.makespan_s)
    np.testing.assert_allclose(t.q_deg[t.offsets[:-1]], s.start)
    assert np.array_equal(np.round(t.q_deg, DECIMALS), t.q_deg)
    assert np.array_equal(np.round(t.t_s, DECIMALS), t.t_s)
    write_commands(t, tmp_path / "commands.csv")
    back = verify(s, read_commands(tmp_path / "commands.csv"))
    assert back.ok, back.violations[:3]


def test_without_the_order_it_keeps_the_field_collides():
    """What keeps moons-0100 clear once retimed is the order of the segments
    that come near each other: without it, neighbours go at once and collide."""
    s = load_scenario(SCENARIOS / "moons-0100.json")
    g = neighbour_graph(s.positioners, s.fiducials)
    q = grid_from_table(plan(s, OFF).table)[1]
    problem = build_warp(s.positioners, g, q)
    assert len(problem.after) and len(problem.ordered)
    loose = replace(problem, after=problem.after[:0], together=problem.together[:0],
                    ordered=problem.ordered[:0])
    checked = verify(s, solve_warp(s.positioners, loose).table)
    assert not checked.ok
    assert any(v.kind == "collision" for v in checked.violations)


def test_the_problem_is_the_same_in_any_number_of_threads():
    """build_warp finds the pairs' constraints in chunks of pairs side by side;
    joined in pair order, they are those of one thread, row for row."""
    s = load_scenario(SCENARIOS / "moons-0100.json")
    g = neighbour_graph(s.positioners, s.fiducials)
    q = grid_from_table(plan(s, OFF).table)[1]
    one = build_warp(s.positioners, g, q)
    assert len(one.after) and len(one.together) and len(one.ordered)
    for threads in (2, 3):
        many = build_warp(s.positioners, g, q, threads=threads)
        for field in ("after", "together", "ordered", "ticks", "moving"):
            np.testing.assert_array_equal(getattr(many, field), getattr(one, field))


def test_a_repair_that_runs_past_the_limit_stops_unconverged():
    """contention-7's direct plan moves everybody at once in small first steps:
    at 20 ms ticks the repair slows it past the plan itself, and stops there (at
    the default 5 ms it uses up its rounds short of it, unconverged too)."""
    s = load_scenario(SCENARIOS / "contention-7.json")
    r = plan(s, OFF)
    limit = r.makespan_s
    result = warp(s.positioners, neighbour_graph(s.positioners, s.fiducials),
                  grid_from_table(r.table)[1], WarpSettings(tick_s=0.02), limit_s=limit)
    assert not result.converged and limit <= result.makespan_s < 2 * limit
    assert result.rounds < WarpSettings().rounds


@pytest.mark.parametrize("speeds, grown", [((1.0, 10.0), 1), ((10.0, 1.0), 0)])
def test_the_acceleration_repair_slows_the_faster_segment(speeds, grown):
    """A knot between a slow and a fast segment (no wait) that breaks the limit by
    9x: only the faster segment is to grow, by that ratio (the slower one
    growing too would only lengthen the motion)."""
    from planner.retime.warp import accel_excess
    moving = np.ones((2, 1), dtype=bool)
    begin = np.array([[0], [10]])
    end = np.array([[0], [10], [20]])
    dq = np.array([[[speeds[0], 0.0]], [[speeds[1], 0.0]]])       # deg per 10 ticks
    grow = np.zeros((2, 1))
    assert accel_excess(moving, begin, end, dq, np.array([[0.01, 0.01]]), grow,
                         rest_ends=False)
    assert grow[grown, 0] == pytest.approx(9.0) and grow[1 - grown, 0] == 0.0


def test_motions_start_and_end_at_rest():
    """One segment from t = 0 to the makespan at 1 deg/tick: the spec's
    differences see no knot next to it, but it is checked as if it rested as
    long before and after (1 deg/tick over 10 ticks: 0.1 deg/tick^2, 10x a
    limit of 0.01); at 0.01 deg/tick it is within the limit."""
    from planner.retime.warp import accel_excess
    moving = np.ones((1, 1), dtype=bool)
    begin, end = np.array([[0]]), np.array([[0], [10]])
    amax = np.array([[0.01, 0.01]])
    for fast, rest_ends, hit in ((10.0, True, True), (10.0, False, False), (0.1, True, False)):
        grow = np.zeros((1, 1))
        dq = np.array([[[fast, 0.0]]])
        assert accel_excess(moving, begin, end, dq, amax, grow, rest_ends) is hit
        assert grow[0, 0] == (pytest.approx(10.0) if hit else 0.0)


def test_plan_keeps_a_retiming_that_verifies_and_ends_sooner():
    """A plan that moves three positioners one after the other (3x the bound)
    is retimed: verified, shorter, the same end poses; with --no-warp it is not."""
    s = scenario_from_json(three_doc())

    def one_by_one(scenario, graph, goal, st):
        """Straight joint-space lines, 20 knots each, one positioner at a time."""
        return one_at_a_time(scenario, goal, lambda i, here, to: [to]), "one by one"
    by_one = [strategy_from("direct", one_by_one)]
    st = replace(PlanSettings(), strategies=("direct",), catch_up=CatchUpSettings(active=False),
                 min_time=MinTimeSettings(active=False))
    plain = plan(s, replace(st, warp=WarpSettings(active=False),
                            catch_up=CatchUpSettings(active=False)), strategies=by_one)
    assert plain.status is PlanStatus.COMPLETE and plain.makespan_s > 1.5 * plain.lower_bound_s
    r = plan(s, st, strategies=by_one)
    record = next(a for a in r.attempts if a.strategy == "warp")
    assert record.ok and r.status is PlanStatus.COMPLETE and verify(s, r.table).ok
    assert r.makespan_s == pytest.approx(record.makespan_s)
    assert r.makespan_s < 0.8 * plain.makespan_s, (r.makespan_s, plain.makespan_s)
    last = r.table.offsets[1:] - 1
    np.testing.assert_allclose(r.table.q_deg[last], plain.table.q_deg[plain.table.offsets[1:] - 1],
                               atol=1e-6)


def test_plans_over_the_threshold_are_retimed_and_only_those():
    """A grid is handed to the retiming when its makespan is over min_ratio
    times the bound (1.01 by default: a plan at 1.3x or 1.05x is retimed, one at
    1.005x is not), and never with the retiming off."""
    from planner.io.export import table_from_grid
    from planner.pipeline.polish import warp_grid
    s = scenario_from_json(three_doc())
    q = np.stack([s.start, s.start + 1.0, s.start])      # out by 1 deg and back
    table = table_from_grid(s.positioners.ids, np.array([0.0, 5.0, 13.0]), q)
    st = PlanSettings()
    assert st.warp.min_ratio == pytest.approx(1.01)
    assert warp_grid(st, table, 13.0 / 1.3, s.positioners.ids) is not None
    assert warp_grid(st, table, 13.0 / 1.05, s.positioners.ids) is not None
    assert warp_grid(st, table, 13.0 / 1.005, s.positioners.ids) is None
    off = replace(st, warp=WarpSettings(active=False))
    assert warp_grid(off, table, 13.0 / 1.3, s.positioners.ids) is None


@pytest.mark.parametrize("bad", [{"window_knots": 0}, {"tick_s": 0.0}, {"margin_mm": -1.0},
                                 {"limit_margin": 1.5}, {"rounds": 0}])
def test_bad_warp_settings_are_rejected(bad):
    with pytest.raises(SettingsError):
        WarpSettings(**bad)
