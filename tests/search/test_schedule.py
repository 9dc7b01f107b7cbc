"""The space-time schedule: every motion ends on the goal, within the limits and
the deadline; the search removes the conflicts of small fields; plans verify."""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import check, load_scenario
from planner.io.export import table_from_grid
from planner.model.generate import GenerateSettings, generate
from planner.model.geometry import forward_kinematics, segment_distance
from planner.model.motion import lower_bound_s
from planner.model.neighbours import neighbour_graph
from planner.optimise.clearance import clearances
from planner.pipeline.goals import resolve_goals
from planner.pipeline.plan import plan
from planner.pipeline.result import PlanStatus
from planner.pipeline.settings import PortfolioSettings
from planner.pipeline.strategies.windows import schedule_dt
from planner.search.families import FAMILIES, LINE, build_profiles, motions, trajectories
from planner.search.lattice import LatticeSettings, search_path
from planner.search.schedule import schedule, untangle
from planner.search.settings import ScheduleSettings
from planner.verification import verify

DT = 0.1


def _setup(name: str):
    s = load_scenario(SCENARIOS / f"{name}.json")
    g = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    return s, g, goal


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_every_motion_ends_on_its_goal_within_limits_and_deadline(seed):
    s = load_scenario(SCENARIOS / "contention-7.json")
    pos = s.positioners
    rng = np.random.default_rng(seed)
    lo, hi = pos.joint_range[:, :, 0], pos.joint_range[:, :, 1]
    start = lo + rng.random((pos.n, 2)) * (hi - lo)
    goal = lo + rng.random((pos.n, 2)) * (hi - lo)
    prof = build_profiles(pos, start, goal, DT, 0.995)
    deadline = int(prof.steps[LINE].max()) * 2 + 20
    for i in range(pos.n):
        m = motions(prof, i, deadline, ScheduleSettings())
        assert len(m.kind) and set(m.family) <= set(range(len(FAMILIES)))
        assert np.all(m.finish <= deadline)
        q, elbow, tip = trajectories(prof, pos, i, start[i], m, deadline + 3)  # (K, T, 2)
        e_ref, t_ref = forward_kinematics(pos.subset(np.array([i])), q[:, :, None, :])
        np.testing.assert_array_equal(elbow, e_ref[:, :, 0])
        np.testing.assert_array_equal(tip, t_ref[:, :, 0])
        np.testing.assert_allclose(q[:, -1], np.broadcast_to(goal[i], q[:, -1].shape),
                                   atol=1e-9)
        after = np.arange(deadline + 3)[None] >= m.finish[:, None]
        np.testing.assert_allclose(q[after], np.broadcast_to(goal[i], q[after].shape),
                                   atol=1e-9)                       # at rest from finish on
        np.testing.assert_allclose(q[:, 0], np.broadcast_to(start[i], q[:, 0].shape))
        assert np.all(q >= lo[i] - 1e-9) and np.all(q <= hi[i] + 1e-9)
        v = np.diff(q, axis=1) / DT
        a = np.diff(q, n=2, axis=1) / DT**2
        assert np.all(np.abs(v) <= pos.vmax[i] * (1 + 1e-9))
        assert np.all(np.abs(a) <= pos.amax[i] * (1 + 1e-6))


def test_rows_sampled_when_asked_for_are_the_rows_sampled_at_once():
    """A search that goes on from tiles samples each row's pieces only when it
    asks for them: the same samples, to as many steps as each row needs."""
    s, _, goal = _setup("sdss5-0500")
    eager = build_profiles(s.positioners, s.start, goal, DT, 0.995)
    lazy = build_profiles(s.positioners, s.start, goal, DT, 0.995, sample=False)
    assert lazy.s is None and not lazy.sampled
    np.testing.assert_array_equal(lazy.steps, eager.steps)
    for i in (0, 7, s.n - 1):
        row = lazy.samples(i)
        np.testing.assert_array_equal(row, eager.s[:, i, :row.shape[1]])
        assert np.all(eager.s[:, i, row.shape[1]:] == row[:, -1:])   # at the end after
    assert sorted(lazy.sampled) == [0, 7, s.n - 1]


def test_profiles_are_one_ruckig_time_optimal_move_per_piece():
    s, _, goal = _setup("contention-7")
    prof = build_profiles(s.positioners, s.start, goal, DT, 1.0)
    # The line of the slowest positioner takes the lower bound (its slower joint).
    assert prof.duration[LINE].max() == pytest.approx(
        lower_bound_s(s.positioners, s.start, goal), rel=1e-3)
    assert np.all(prof.s[..., 0] == 0.0)
    ends = prof.s[np.arange(prof.s.shape[0])[:, None], np.arange(s.n)[None], prof.steps]
    moving = np.abs(prof.delta).max(axis=2) > 1e-9
    np.testing.assert_array_equal(ends, moving.astype(float))


def test_schedule_of_the_contention_case_needs_no_search():
    s, g, goal = _setup("contention-7")
    bound = lower_bound_s(s.positioners, s.start, goal)
    r = schedule(s.positioners, g, s.fiducials, s.start, goal, bound)
    assert r.converged and not len(r.conflicts)
    assert r.times[-1] <= 1.02 * bound
    assert verify(s, table_from_grid(s.positioners.ids, r.times, r.q)).ok


def test_schedule_resolves_the_swap_by_waiting_or_folding():
    """The swap's straight lines collide; the schedule finds a conflict-free
    timing (one arm folds out of the way or waits) and it verifies."""
    s, g, goal = _setup("swap-2")
    bound = lower_bound_s(s.positioners, s.start, goal)
    r = schedule(s.positioners, g, s.fiducials, s.start, goal, bound,
                 ScheduleSettings(stretch=(1.0, 1.5, 2.0)))
    assert r.converged
    assert set(r.family) != {0}                  # not both on their straight lines
    result = verify(s, table_from_grid(s.positioners.ids, r.times, r.q))
    assert result.ok, result.violations[:3]


def test_schedule_is_deterministic_for_a_seed():
    s = generate(GenerateSettings(preset="sdss5", n=30, seed=4))
    g = neighbour_graph(s.positioners)
    goal, _ = resolve_goals(s, check(s, g), g)
    bound = lower_bound_s(s.positioners, s.start, goal)
    a, b = (schedule(s.positioners, g, s.fiducials, s.start, goal, bound) for _ in range(2))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.family, b.family)


@pytest.mark.parametrize("preset,seed", [("desi", 1), ("pfs", 2), ("moons", 3), ("sdss5", 5)])
def test_generated_fields_plan_complete_and_verified(preset, seed):
    s = generate(GenerateSettings(preset=preset, n=40, seed=seed))
    r = plan(s)
    assert r.status is PlanStatus.COMPLETE, [a.detail for a in r.attempts]
    assert verify(s, r.table).ok
    assert r.makespan_s <= 1.5 * r.lower_bound_s


def test_lattice_searches_in_worker_processes_are_deterministic(monkeypatch):
    """Searches of positioners that are not neighbours run in two processes; the
    picks do not depend on which finishes first."""
    from planner.workers import Workers
    calls = []
    submit = Workers.submit
    monkeypatch.setattr(Workers, "submit", lambda self, *a: calls.append(1) or submit(self, *a))
    s = generate(GenerateSettings("sdss5", 120, seed=1))
    g = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    bound = lower_bound_s(s.positioners, s.start, goal)
    runs = [schedule(s.positioners, g, s.fiducials, s.start, goal, bound,
                     ScheduleSettings(workers=2)) for _ in range(2)]
    assert calls, "no search ran in a worker process"
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].family, runs[1].family)


def test_a_resumed_schedule_equals_one_run_from_the_start():
    sc = generate(GenerateSettings(preset="moons", n=50, seed=2))
    g = neighbour_graph(sc.positioners, sc.fiducials)
    goal, _ = resolve_goals(sc, check(sc, g), g)
    bound = lower_bound_s(sc.positioners, sc.start, goal)
    run = lambda stretch, resume=None: schedule(  # noqa: E731
        sc.positioners, g, sc.fiducials, sc.start, goal, bound,
        ScheduleSettings(stretch=stretch), resume)
    first = run((1.0,))
    assert not first.converged          # conflicts left at the first deadline
    whole, resumed = run((1.0, 1.1, 1.2)), run((1.0, 1.1, 1.2), first)
    assert resumed.converged and resumed.stretch == whole.stretch
    np.testing.assert_array_equal(resumed.q, whole.q)
    assert resumed.iterations == whole.iterations


def test_untangle_clears_a_pair_whose_partner_needs_a_third_row_out_of_the_way():
    """SDSS-V 500 seed 1 around one of its sweeps (27 positioners): row 200
    turns alpha by 345 deg past rows 188 and 152, and the search leaves a pair in
    conflict at every deadline. Untangled, 200 goes first with its partner
    resting, the partner goes with one neighbour ignored, that neighbour goes
    around them both: clear, from the starts to the goals, within the limits,
    and the schedule it went on from is as it was."""
    sc = generate(GenerateSettings(preset="sdss5", n=500, seed=1))
    g = neighbour_graph(sc.positioners, sc.fiducials)
    sub = sc.subset(g.with_neighbours(np.array([188, 200, 152])))
    g = neighbour_graph(sub.positioners, sub.fiducials)
    goal, _ = resolve_goals(sub, check(sub, g), g)
    bound = lower_bound_s(sub.positioners, sub.start, goal)
    st_ = ScheduleSettings(dt_s=schedule_dt(sub.positioners, 0.1, PortfolioSettings()))
    r = schedule(sub.positioners, g, sub.fiducials, sub.start, goal, bound, st_)
    assert not r.converged and len(r.conflicts) == 1
    q_before = r.continuation[0].q.copy()
    u = untangle(sub.positioners, g, sub.fiducials, sub.start, goal, bound, r, st_)
    assert u.converged and not len(u.conflicts)
    np.testing.assert_array_equal(r.continuation[0].q, q_before)
    np.testing.assert_allclose(u.q[0], sub.start)
    np.testing.assert_allclose(u.q[-1], goal)
    assert verify(sub, table_from_grid(sub.positioners.ids, u.times, u.q)).ok
    assert u.times[-1] <= 1.2 * bound + st_.dt_s        # within the last deadline


def test_a_park_and_pass_clears_a_pair_single_searches_leave():
    """nextgen 40 seed 31: without park-and-pass moves a pair stays in conflict at
    every deadline; with them one row parks while the other passes, the search
    converges and the plan verifies (the row's two searched legs join into one
    motion that keeps the limits and the clearances)."""
    s = generate(GenerateSettings(preset="nextgen", n=40, seed=31))
    g = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    bound = lower_bound_s(s.positioners, s.start, goal)
    parked, unparked = (schedule(s.positioners, g, s.fiducials, s.start, goal, bound,
                                 ScheduleSettings(dt_s=schedule_dt(s.positioners, DT, PortfolioSettings()),
                                                  workers=1, park_poses=k))
                        for k in (3, 0))
    assert not unparked.converged and len(unparked.conflicts)
    assert parked.converged
    result = verify(s, table_from_grid(s.positioners.ids, parked.times, parked.q))
    assert result.ok, result.violations[:3]


def test_park_poses_keep_clear_of_the_neighbours_ends():
    """Every park pose offered to a row keeps more than the clearance needed from
    each neighbour's start and goal poses (so parking there is never the conflict)."""
    from planner.search import lattice_moves, moves
    s = generate(GenerateSettings(preset="nextgen", n=40, seed=31))
    pos = s.positioners
    g = neighbour_graph(pos, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    fld = moves.search_field(pos, g, s.fiducials, s.start, goal, ScheduleSettings(margin_mm=0.1))
    offered = 0
    for b in np.unique(g.pairs[:20, 1]):
        poses = lattice_moves.park_poses_of(fld, int(b), s.start, goal, 3)
        assert len(poses) <= 3
        offered += len(poses)
        nb, pid = fld.neighbours(int(b))
        limit = fld.need[pid] + pos.buffer[b] + pos.buffer[nb]
        for park in poses:
            e, t = forward_kinematics(pos.subset(np.array([b])), park[None])
            for q in (s.start, goal):
                en, tn = forward_kinematics(pos.subset(nb), q[nb])
                assert (segment_distance(e, t, en, tn) >= limit).all()
    assert offered


def test_a_schedule_goes_on_with_rows_left_resting():
    """rested(): rows of a converged schedule rest on their starts; the search goes
    on from it (as a part of the field where those rows start and end there) and
    removes the conflicts that resting made (those rows may move aside and back)."""
    from planner.search import schedule as mod
    sc = generate(GenerateSettings(preset="moons", n=50, seed=2))
    pos = sc.positioners
    g = neighbour_graph(pos, sc.fiducials)
    goal, _ = resolve_goals(sc, check(sc, g), g)
    st_ = ScheduleSettings(workers=1)
    bound = lower_bound_s(pos, sc.start, goal)
    first = schedule(pos, g, sc.fiducials, sc.start, goal, bound, st_)
    assert first.converged
    def collides_resting(i, q):
        q = q.copy()
        q[:, i] = sc.start[i]
        return (clearances(pos, q, g.pairs[(g.pairs == i).any(axis=1)]) < 0).any()
    # Rows whose start collides with the others' motions, but not with their goals.
    rows = np.array([i for i in range(pos.n) if collides_resting(i, first.q)
                     and not collides_resting(i, goal[None])][:3])
    assert len(rows) == 3
    part = mod.rested(pos, first, rows, sc.start)
    assert first.continuation[0].q[-1, rows].tolist() == goal[rows].tolist()   # untouched
    goal2 = goal.copy()
    goal2[rows] = sc.start[rows]
    naive = verify(sc, table_from_grid(pos.ids, first.times, part.continuation[0].q[
        :len(first.times)]))
    assert not naive.ok                 # resting there collides with the others' motions
    went_on = schedule(pos, g, sc.fiducials, sc.start, goal2,
                       lower_bound_s(pos, sc.start, goal2), st_, parts=[(np.arange(pos.n), part)])
    assert went_on.converged
    np.testing.assert_allclose(went_on.q[[0, -1]], np.stack([sc.start, goal2]))
    result = verify(sc, table_from_grid(pos.ids, went_on.times, went_on.q))
    assert result.ok, result.violations[:3]


def test_tightening_moves_a_late_row_earlier_and_keeps_everyone_clear():
    """A row of a converged schedule given a late lattice path (leaving 5 s late, in
    30 deg rest-to-rest pieces) ends well after its straight move would;
    tightening gives it the earliest path of its long-reach lattice, and the
    schedule stays conflict-free (the arms keep their clearances at every sample)."""
    from planner.search import lattice_moves, moves
    from planner.search import schedule as mod
    sc = generate(GenerateSettings(preset="sdss5", n=50, seed=1))
    pos = sc.positioners
    g = neighbour_graph(pos, sc.fiducials)
    goal, _ = resolve_goals(sc, check(sc, g), g)
    st_ = ScheduleSettings(workers=1, tighten_rows=0)
    bound = lower_bound_s(pos, sc.start, goal)
    first = schedule(pos, g, sc.fiducials, sc.start, goal, bound, st_)
    assert first.converged
    state = copy.deepcopy(first.continuation[0])
    state.grow(len(state.q) + 100)
    fld = moves.search_field(pos, g, sc.fiducials, sc.start, goal, st_)
    none = np.zeros(0, dtype=np.int64)
    i = int(np.argmax(np.abs(goal - sc.start)[:, 0]))       # the longest alpha move
    slow = search_path(pos, i, sc.start[i], goal[i],
                       lattice_moves.obstacles_of(fld, state, i, none, none, sc.start), st_.dt_s,
                       len(state.q) - 1, len(state.q), LatticeSettings(reach=1),
                       earliest_move=50)
    lattice_moves.take_path(fld, state, i, slow)
    line_s = build_profiles(pos, sc.start, goal, st_.dt_s, st_.limit_margin).duration[LINE]
    assert state.count[i] == 0 and slow.end_s > line_s[i] + 2.0
    late_q = state.q.copy()
    moved = lattice_moves.tighten_state(fld, state, sc.start, goal, 0.0, line_s,
                         replace(st_, tighten_rows=20))
    assert moved >= 1 and state.end_s[i] < slow.end_s - 2.0
    assert not state.count.any()
    assert (clearances(pos, state.q, g.pairs) >= 0).all()
    # The same on the grid alone (a refined schedule's): row i arrives as early.
    q, moved = mod.tighten(pos, g, sc.fiducials, sc.start, goal, late_q, 0.0,
                           replace(st_, tighten_rows=20))
    arrived = np.flatnonzero(np.abs(q[:, i] - goal[i]).max(axis=1) > 1e-9)[-1] + 1
    assert moved >= 1 and arrived * st_.dt_s <= state.end_s[i] + st_.dt_s
    assert (clearances(pos, q, g.pairs) >= 0).all()
