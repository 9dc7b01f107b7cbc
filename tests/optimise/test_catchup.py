"""The catch-up (planner.catchup): latecomers re-timed with everyone else fixed."""
from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import one_at_a_time, strategy_from, three_doc

from planner.feasibility.check import check
from planner.io.export import CommandTable
from planner.io.scenario_file import scenario_from_json
from planner.model.errors import SettingsError
from planner.model.motion import min_durations
from planner.model.neighbours import neighbour_graph
from planner.optimise.catchup import catch_up, replaced
from planner.optimise.catchup_qp import (
    HAD_FLOOR_MM,
    STILL_DEG_S,
    CatchUpSettings,
    asked_mm,
    build_catch_up,
    finish_times,
    next_tier,
    solve_catch_up,
    squeezed,
)
from planner.optimise.mintime import MinTimeSettings
from planner.optimise.repath import repath
from planner.pipeline.goals import resolve_goals
from planner.pipeline.plan import plan
from planner.pipeline.result import PlanStatus
from planner.pipeline.settings import PlanSettings
from planner.retime.warp import WarpSettings
from planner.verification import Violation, verify


def _one_by_one():
    """The three-positioner scenario, its graph, and a verified table in which
    they move one after the other (the last ends at about 3x the bound)."""
    s = scenario_from_json(three_doc())
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    table = one_at_a_time(s, goal, lambda i, here, to: [to]).as_written()
    assert verify(s, table).ok
    return s, graph, goal, table


def test_finish_times_keep_room_for_a_stop_the_finite_differences_spread_over_a_rest():
    """A row that moves at 10 deg/s until t = 1 s and then rests 4 s may rest from
    t = 1 + (2 * 10 / (0.99 * 45) - 0.1) s (the spec's acceleration at its last
    moving knot is then within the limit); a row that never moves finishes at 0."""
    table = CommandTable(ids=np.array([1, 2]), offsets=np.array([0, 4, 6]),
                         t_s=np.array([0.0, 0.9, 1.0, 5.0, 0.0, 5.0]),
                         q_deg=np.array([[0.0, 0], [0, 0], [1.0, 0], [1.0, 0],
                                         [3.0, 4.0], [3.0, 4.0]]))
    amax = np.full((2, 2), 45.0)
    finish = finish_times(table, amax)
    assert finish[0] == pytest.approx(1.0 + 2 * 10.0 / (0.99 * 45.0) - 0.1)
    assert finish[1] == 0.0


def test_the_next_tier_is_what_ends_after_the_gap_or_the_latest_few():
    finish = np.array([10.0, 30.0, 29.5, 20.0, 28.0])
    rows, end_s = next_tier(finish, 0.03, 8)           # after 29.1 s: rows 1 and 2
    assert rows.tolist() == [1, 2] and end_s == pytest.approx(30.0 * 0.97)
    rows, end_s = next_tier(finish, 0.5, 2)            # more than 2: the 2 latest
    assert rows.tolist() == [1, 2] and end_s == pytest.approx(28.0)
    assert next_tier(np.array([5.0, 5.0]), 0.03, 1) is None  # the next ends at the makespan


def test_squeezed_motion_loses_its_waits_keeps_its_path_and_ends_in_time():
    """Move 10 deg in 1 s, wait 5 s, move back in 1 s: at 10 deg/s, squeezed to
    end by 4 s, it still goes out and back in 1 s each, waits 2 s, and ends at 4
    s; by 1.5 s it cannot. At 20 deg/s it can: each interval keeps what it needs
    at that speed and loses the same fraction of the rest."""
    t = np.array([0.0, 1.0, 6.0, 7.0])
    q = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    times = np.linspace(0.0, 4.0, 41)
    out = squeezed(t, q, np.array([10.0, 10.0]), 4.0, times)
    assert out[10, 0] == pytest.approx(10.0) and out[30, 0] == pytest.approx(10.0)
    assert out[-1, 0] == pytest.approx(0.0) and out[35, 0] == pytest.approx(5.0)
    assert squeezed(t, q, np.array([10.0, 10.0]), 1.5, times) is None
    fast = squeezed(t, q, np.array([20.0, 20.0]), 1.5, np.linspace(0.0, 1.5, 16))
    assert fast[-1, 0] == pytest.approx(0.0) and fast[6, 0] == pytest.approx(10.0)
    assert fast[5, 0] == pytest.approx(10.0 * 0.5 / (0.5 + 0.5 / 12))


def test_a_latecomer_is_caught_up_verified_with_the_same_end_poses():
    s, graph, goal, table = _one_by_one()
    result = catch_up(s, graph, table)
    assert verify(s, result.table).ok and result.verification.ok   # (its last tier's)
    assert result.table.makespan_s < 0.8 * table.makespan_s, result.detail
    assert result.qps > 0 and "latecomers" in result.detail
    last = result.table.offsets[1:] - 1
    np.testing.assert_allclose(result.table.q_deg[last], goal, atol=1e-6)


def test_built_problem_frees_the_latecomers_and_rests_the_others_where_they_ended():
    """The problem is built before it is solved: its free rows hold the
    latecomer, its grid ends when asked, the free rows rest from their knot
    ``until`` on (the latecomer for the last interval); solved, its rows keep
    the limits at the grid's spacing."""
    s, graph, goal, table = _one_by_one()
    st = CatchUpSettings()
    finish = finish_times(table, s.positioners.amax)
    late, end_s = next_tier(finish, 0.03, st.max_rows)
    assert late.tolist() == [2]
    free = graph.with_neighbours(late)
    problem = build_catch_up(s.positioners, graph, table, late, free, end_s, st)
    assert problem.end_s == pytest.approx(end_s) and set(late) <= set(problem.free)
    h = problem.times[1] - problem.times[0]
    for a, r in enumerate(problem.free):
        rest = problem.q[problem.until[a]:, r]
        if r in late:       # on its goal for the last interval: the stop's room
            assert problem.until[a] == len(problem.times) - 2
        else:       # a neighbour rests from where it ended before (and time to stop)
            ramp = (s.positioners.vmax[free] / s.positioners.amax[free]).max()
            assert problem.until[a] * h <= min(end_s, finish[r] + ramp) + h
            np.testing.assert_allclose(rest, rest[-1:].repeat(len(rest), axis=0), atol=1e-9)
    out = solve_catch_up(s.positioners, graph, problem, st)
    assert out.ok
    steps = np.abs(np.diff(out.q[:, problem.free], axis=0))
    seconds = np.abs(np.diff(out.q[:, problem.free], n=2, axis=0))
    pos = s.positioners
    assert (steps <= pos.vmax[problem.free] * h * (st.limit_margin + 0.01)).all()
    assert (seconds <= pos.amax[problem.free] * h * h * (st.limit_margin + 0.01)).all()


def test_a_pair_that_had_less_than_the_floor_is_asked_the_floor():
    """What a pair had is sampled at chords the table does not run, and can be
    below 0 where the table keeps its clearance; such a pair is asked
    HAD_FLOOR_MM, not 0 (the SCP's tolerance leaves it a hair short of 0), and
    never more than the margin."""
    s, graph, goal, table = _one_by_one()
    st = CatchUpSettings()
    late, end_s = next_tier(finish_times(table, s.positioners.amax), 0.03, st.max_rows)
    problem = build_catch_up(s.positioners, graph, table, late,
                             graph.with_neighbours(late), end_s, st)
    had = np.linspace(-0.02, 1.0, len(problem.pairs))
    asked = asked_mm(s.positioners, replace(problem, had_mm=had), st.margin_mm)
    assert (asked >= HAD_FLOOR_MM - 1e-12).all() and (asked <= st.margin_mm + 1e-12).all()
    low = had < HAD_FLOOR_MM
    np.testing.assert_allclose(asked[low], HAD_FLOOR_MM)
    np.testing.assert_allclose(asked[~low], np.minimum(had[~low], st.margin_mm))


def _replaced_row_by_row(table, rows, times, q, amax):
    """What :func:`planner.catchup.replaced` does, a row at a time: the free rows
    on the grid, the others up to the end of their last move, each then
    resting until the new makespan."""
    finish = finish_times(table, amax)
    free = np.isin(np.arange(table.n), rows)
    makespan = max(times[-1], finish[~free].max(initial=0.0))
    parts = []
    for k in range(table.n):
        if free[k]:
            t, qq = times, q[:, list(rows).index(k)]
        else:
            t, qq = table.knots(k)
            moving = np.flatnonzero(np.abs(np.diff(qq, axis=0)).max(axis=1, initial=0.0)
                                    > STILL_DEG_S * np.diff(t))
            end = (moving[-1] if len(moving) else -1) + 2
            t, qq = t[:max(end, 1)], qq[:max(end, 1)]
        if t[-1] < makespan - 1e-9 or len(t) == 1:
            t, qq = np.append(t, makespan), np.concatenate([qq, qq[-1:]])
        parts.append((t, qq))
    counts = [len(t) for t, _ in parts]
    return CommandTable(table.ids, np.concatenate([[0], np.cumsum(counts)]),
                        np.concatenate([t for t, _ in parts]),
                        np.concatenate([qq for _, qq in parts])).as_written()


@pytest.mark.parametrize("rows", [[2], [0, 2], [1]])
def test_replaced_rows_move_on_the_grid_and_the_others_rest_after_their_last_move(rows):
    s, graph, goal, table = _one_by_one()
    pos = s.positioners
    rows = np.array(rows)
    times = np.linspace(0.0, 0.7 * table.makespan_s, 41)
    q = table.sample(times, rows) + np.random.default_rng(1).normal(0.0, 0.01, (41, len(rows), 2))
    got = replaced(table, rows, times, q, pos.amax)
    want = _replaced_row_by_row(table, rows, times, q, pos.amax)
    for name in ("ids", "offsets", "t_s", "q_deg"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_a_groups_problem_does_not_depend_on_the_makespan_of_the_others():
    """The latecomer's problem is the same when everybody rests 0.37 s longer at
    the end (the makespan another group's catch-up moves): the same warm start,
    rests and clearances it had (sampled from 0, not over the makespan), so a
    tier solved side by side gives what one solved group after group does."""
    s, graph, goal, table = _one_by_one()
    longer = CommandTable(table.ids, table.offsets + np.arange(table.n + 1),
                          np.concatenate([np.append(*[table.knots(k)[0], table.makespan_s + 0.37])
                                          for k in range(table.n)]),
                          np.concatenate([np.concatenate([table.knots(k)[1], table.knots(k)[1][-1:]])
                                          for k in range(table.n)]))
    assert longer.makespan_s == pytest.approx(table.makespan_s + 0.37)
    st = CatchUpSettings()
    late = np.array([2])
    end_s = 0.8 * table.makespan_s
    a, b = (build_catch_up(s.positioners, graph, t, late, late, end_s, st) for t in (table, longer))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.until, b.until)
    np.testing.assert_array_equal(a.had_mm, b.had_mm)


def test_a_tier_that_fails_verification_is_tried_again_strict_and_not_kept(monkeypatch):
    """Each table of a tier fails verification with a planted collision of the
    latecomer (the third) and the second, then of the latecomer and the first:
    the tier is tried VERIFY_RETRIES times more on the fine grid, the pairs
    that collided so far asked their full margin (the others not); where the
    same pair collides again, no more tries; nothing is kept."""
    s, graph, goal, table = _one_by_one()
    module = sys.modules["planner.optimise.catchup"]
    ids = s.positioners.ids
    plain = verify(s, table)
    others = iter([1, 0, 0, 0])

    def planted(*a, **k):
        hit = Violation("collision", int(ids[2]), 1.0, -0.1, 0.0, "capsules overlap",
                        other=int(ids[next(others)]))
        return replace(plain, violations=(hit,))
    monkeypatch.setattr(module, "verify", planted)
    built = []
    real = module.build_catch_up

    def spy(*a):
        problem = real(*a)
        built.append((a[6].dt_s, a[7], problem))
        return problem
    monkeypatch.setattr(module, "build_catch_up", spy)
    st = CatchUpSettings(rounds=1)
    result = catch_up(s, graph, table, st)
    assert result.table is table and result.verification is None
    assert result.detail.count("verification failed") == 1 + st.verify_retries
    assert [0 if strict is None else len(strict) for _, strict, _ in built] == [0, 1, 2]
    assert [dt for dt, _, _ in built] == [st.dt_s, st.fine_dt_s, st.fine_dt_s]
    np.testing.assert_array_equal(built[1][1], [[1, 2]])
    np.testing.assert_array_equal(built[2][1], [[0, 2], [1, 2]])
    for (_, strict, problem) in built[1:]:
        named = np.isin(problem.pairs[:, 0] * 3 + problem.pairs[:, 1],
                        strict[:, 0] * 3 + strict[:, 1])
        assert named.any()
        assert np.isinf(problem.had_mm[named]).all()
        assert np.isfinite(problem.had_mm[~named]).all()
    # The same pair again: one try more, not two.
    others = iter([1, 1, 1])
    built.clear()
    again = catch_up(s, graph, table, st)
    assert again.detail.count("verification failed") == 2 and len(built) == 2


def test_a_tier_that_fails_verification_without_a_collision_is_tried_again_once(monkeypatch):
    """A planted velocity violation names no pair: the tier is tried again on the
    fine grid once (a second try would be the same), and nothing is kept."""
    s, graph, goal, table = _one_by_one()
    module = sys.modules["planner.optimise.catchup"]
    planted = Violation("velocity", int(s.positioners.ids[2]), 1.0, 99.0, 1.0, "too fast")
    failed = replace(verify(s, table), violations=(planted,))
    monkeypatch.setattr(module, "verify", lambda *a, **k: failed)
    result = catch_up(s, graph, table, CatchUpSettings(rounds=1))
    assert result.table is table and result.detail.count("verification failed") == 2
    assert "on a 0.1 s grid, 0 pairs asked" in result.detail


def test_plan_catches_up_a_slow_plan_and_not_with_catch_up_off():
    """A plan that moves three positioners one after the other, with the
    retiming off (1.54x the bound), is caught up: verified, within 1.3x the
    bound, where it stops; with --no-catch-up not."""
    s = scenario_from_json(three_doc())

    def one_by_one(scenario, graph, goal, st):
        return one_at_a_time(scenario, goal, lambda i, here, to: [to]), "one by one"
    by_one = [strategy_from("direct", one_by_one)]
    st = PlanSettings(strategies=("direct",), warp=WarpSettings(active=False),
                      min_time=MinTimeSettings(active=False))
    off = plan(s, replace(st, catch_up=CatchUpSettings(active=False)), strategies=by_one)
    on = plan(s, st, strategies=by_one)
    assert on.status is PlanStatus.COMPLETE and verify(s, on.table).ok
    record = next(a for a in on.attempts if a.strategy == "catch-up")
    # It stops once within CatchUpSettings.enough times the bound.
    assert record.ok and on.makespan_s <= CatchUpSettings().enough * on.lower_bound_s
    assert off.makespan_s > 1.5 * off.lower_bound_s
    assert "catch_up" in on.timings_s and "catch_up" not in off.timings_s


@pytest.mark.parametrize("bad", [{"dt_s": 0.0}, {"gaps": ()}, {"gaps": (1.5,)},
                                 {"max_rows": 0}, {"limit_margin": 1.5}, {"margin_mm": -1.0}])
def test_bad_catch_up_settings_are_rejected(bad):
    with pytest.raises(SettingsError):
        CatchUpSettings(**bad)


def test_cli_catch_up_flags_reach_the_settings_and_a_bad_budget_exits_2(tmp_path, capsys):
    from conftest import SCENARIOS

    from planner.cli import build_parser, main, plan_settings
    args = build_parser().parse_args(["plan", str(SCENARIOS / "swap-2.json"), "--out",
                                      str(tmp_path / "p"), "--catch-up-qps", "7"])
    assert plan_settings(args).catch_up == CatchUpSettings(qp_budget=7)
    args = build_parser().parse_args(["plan", str(SCENARIOS / "swap-2.json"), "--out",
                                      str(tmp_path / "p"), "--no-catch-up"])
    assert plan_settings(args).catch_up.active is False
    out = tmp_path / "bad"
    assert main(["plan", str(SCENARIOS / "swap-2.json"), "--out", str(out),
                 "--catch-up-qps", "0"]) == 2
    assert "--catch-up-qps" in capsys.readouterr().err and not out.exists()


def test_a_latecomer_gets_a_lattice_path_that_arrives_in_time_and_verifies():
    """The last of three positioners moving one after the other, re-pathed
    through the lattice with the others fixed: it leaves its start, arrives on
    its goal by the tier's end and rests there; its knots keep the limits, and
    the table with it verifies. Asked to arrive sooner than its own fastest
    move, it gets none."""
    s, graph, goal, table = _one_by_one()
    pos, st = s.positioners, CatchUpSettings()
    finish = finish_times(table, pos.amax)
    late, end_s = next_tier(finish, 0.1, st.max_rows)
    assert late.tolist() == [2]
    times, q = repath(s, graph, table, late, end_s, st.fine_dt_s, st.margin_mm, st.lattice,
                      st.limit_margin)
    assert times[-1] <= end_s + st.fine_dt_s and q.shape == (len(times), 1, 2)
    np.testing.assert_allclose(q[0, 0], s.start[2], atol=1e-9)
    np.testing.assert_allclose(q[-2:, 0], goal[[2, 2]], atol=1e-9)
    h = times[1] - times[0]
    steps, seconds = np.abs(np.diff(q, axis=0)), np.abs(np.diff(q, n=2, axis=0))
    assert (steps <= pos.vmax[2] * h * (1 + 1e-9)).all()
    assert (seconds <= pos.amax[2] * h * h * (1 + 1e-9)).all()
    caught = replaced(table, late, times, q, pos.amax)
    assert caught.makespan_s < table.makespan_s and verify(s, caught.as_written()).ok
    fastest = min_durations(pos.subset(late), s.start[late], goal[late]).max()
    assert repath(s, graph, table, late, 0.5 * fastest, st.fine_dt_s, st.margin_mm,
                  st.lattice, st.limit_margin) is None


def test_where_the_qps_fall_short_the_latecomer_gets_a_lattice_path(monkeypatch):
    """Every QP try planted short of clearance (no fixed row to free): with
    ``repath`` the tier is caught up on a lattice path and verifies; without,
    nothing is kept."""
    s, graph, goal, table = _one_by_one()
    module = sys.modules["planner.optimise.catchup"]
    real = module.solve_catch_up

    def short(pos, graph, problem, settings):
        out = real(pos, graph, problem, settings)
        return replace(out, ok=False, worst_mm=-1.0, blocking=problem.free[:0])
    monkeypatch.setattr(module, "solve_catch_up", short)
    caught = catch_up(s, graph, table, CatchUpSettings(rounds=1, nlp=False))
    assert caught.verification.ok and caught.table.makespan_s < 0.8 * table.makespan_s
    assert caught.tries[0].endswith("min clearance -1.000 mm")
    assert caught.tries[1].startswith("[12] by") and "lattice paths" in caught.tries[1]
    kept = catch_up(s, graph, table, CatchUpSettings(rounds=1, repath=False, nlp=False))
    assert kept.table is table and "lattice" not in kept.detail
    # With the NLP on, IPOPT catches the tier the QPs left short, before any lattice.
    by_nlp = catch_up(s, graph, table, CatchUpSettings(rounds=1, nlp=True))
    assert by_nlp.verification.ok and by_nlp.table.makespan_s < table.makespan_s - 1.0
    assert "IPOPT" in by_nlp.tries[1] and "lattice" not in by_nlp.detail
