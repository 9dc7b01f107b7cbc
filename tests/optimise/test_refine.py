"""Refinement: SCP (OSQP) removes the collisions of a colliding warm start; the
uniform time scaling respects the limits; a dense field plans complete (slow)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import check, load_scenario
from planner.io.export import table_from_grid
from planner.model.errors import SettingsError
from planner.model.neighbours import neighbour_graph
from planner.optimise.clearance import clearances, exact_rows_below
from planner.optimise.refine import knot_times, refine, refine_windows, window_groups
from planner.optimise.scp import SECOND, STEP, difference_rows
from planner.optimise.settings import RefineSettings
from planner.pipeline.goals import resolve_goals
from planner.pipeline.plan import plan
from planner.pipeline.result import PlanStatus
from planner.retime.speedup import excess_rows, knot_floors, slow_down, smooth
from planner.verification import verify
from planner.workers import Workers


@pytest.mark.parametrize("deep_eps", [RefineSettings().deep_eps, RefineSettings().eps])
def test_refinement_uncrosses_the_swap_case(deep_eps):
    """The straight joint-space swap drives the two arms through each other; SCP
    bends it into a verified, collision-free motion, whether its QPs linearised deep
    in collision are solved loosely (the default) or as tightly as the rest."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    g = neighbour_graph(s.positioners)
    goal, _ = resolve_goals(s, check(s, g), g)
    k = np.linspace(0, 1, 40)[:, None, None]
    warm = s.start[None] + k * (goal - s.start)[None]
    assert clearances(s.positioners, warm, g.pairs).min() < 0  # the warm start collides
    r = refine(s.positioners, g, warm, RefineSettings(deep_eps=deep_eps))
    assert r.min_clearance_mm >= 0 and r.iterations >= 1
    np.testing.assert_array_equal(r.q[0], s.start)
    np.testing.assert_allclose(r.q[-1], goal, atol=1e-9)
    table = table_from_grid(s.positioners.ids, knot_times(s.positioners, r.q), r.q)
    result = verify(s, table)
    assert result.ok, result.violations[:3]
    assert result.reached.all()


@pytest.mark.parametrize("field", ["eps", "deep_eps"])
def test_a_tolerance_that_is_not_positive_is_refused(field):
    with pytest.raises(SettingsError, match=field):
        RefineSettings(**{field: 0.0})


def test_knot_times_meet_the_limits_and_beat_uniform_scaling():
    s = load_scenario(SCENARIOS / "contention-7.json")
    rng = np.random.default_rng(0)
    # A path that is gentle except for a few sharp stretches.
    q = np.cumsum(rng.normal(0, 0.3, (60, s.n, 2)), axis=0) + 90.0
    q[20:25] += np.linspace(0, 20, 5)[:, None, None]
    t = knot_times(s.positioners, q)
    h = np.diff(t)
    v = np.abs(np.diff(q, axis=0)) / h[:, None, None]
    a = np.abs(np.diff(v, axis=0)) / ((h[1:] + h[:-1]) / 2)[:, None, None]
    assert np.all(v <= s.positioners.vmax) and np.all(a <= s.positioners.amax)
    # The uniform grid must satisfy its worst knot everywhere: it is slower.
    dq = np.abs(np.diff(q, axis=0))
    h_u = max(np.max(dq / s.positioners.vmax),
              np.sqrt(np.max(np.abs(np.diff(q, n=2, axis=0)) / s.positioners.amax)))
    assert t[-1] < 0.8 * h_u * (len(q) - 1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["moons-batch1-0052", "moons-batch2-0054", "moons-batch1-0106"])
def test_dense_moons_fields_plan_complete(name):
    """Random starts entangle these fields: the whole-field SCP plans them."""
    s = load_scenario(SCENARIOS / f"{name}.json")
    r = plan(s)
    assert r.status is PlanStatus.COMPLETE
    assert verify(s, r.table).ok
    assert r.makespan_s < 3.0 * r.lower_bound_s


def test_knot_times_keep_a_feasible_grid_and_only_lengthen_where_needed():
    s = load_scenario(SCENARIOS / "contention-7.json")
    k = np.linspace(0, 1, 81)[:, None, None]
    q = s.start[None] + (3 * k**2 - 2 * k**3) * 40.0        # smooth, within limits at 0.5 s
    h0 = np.full(80, 0.5)
    t = knot_times(s.positioners, q, h0=h0)
    np.testing.assert_allclose(np.diff(t), h0)            # nothing to change
    q2 = q.copy()
    q2[40:] += 15.0                                       # a jump at knot 40
    h = np.diff(knot_times(s.positioners, q2, h0=h0))
    assert np.all(h >= h0 - 1e-12) and h[39] > 0.5        # only grows, and there
    assert np.allclose(h[:30], 0.5) and np.allclose(h[50:], 0.5)


def test_groups_join_only_positioners_in_trouble_together():
    groups = window_groups(np.array([[0, 1], [1, 2], [5, 6]]), 8)
    assert sorted(map(sorted, (g.tolist() for g in groups))) == [[0, 1, 2], [5, 6]]


def test_refine_windows_fixes_a_collision_and_leaves_the_rest_alone():
    """The swap case's straight lines collide in the middle of a long grid: only a
    window around the collision changes, and it ends collision-free."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    g = neighbour_graph(s.positioners)
    goal, _ = resolve_goals(s, check(s, g), g)
    k = np.concatenate([np.zeros(60), np.linspace(0, 1, 61), np.ones(60)])[:, None, None]
    q = s.start[None] + k * (goal - s.start)[None]
    clear = clearances(s.positioners, q, g.pairs)
    hit = np.flatnonzero((clear < 0).any(axis=1)) // 2
    assert hit.min() > 60 and hit.max() < 121
    r = refine_windows(s.positioners, g, q, pad=20)
    assert r.ok and r.min_clearance_mm >= 0
    lo, hi = hit.min() - 21, hit.max() + 22
    np.testing.assert_array_equal(r.q[:lo], q[:lo])
    np.testing.assert_array_equal(r.q[hi + 1:], q[hi + 1:])


def _swap_out_and_back():
    """The swap case's straight lines out and back, one collision each way: the
    scenario, its graph and the grid (K, 2, 2) deg."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    g = neighbour_graph(s.positioners)
    goal, _ = resolve_goals(s, check(s, g), g)
    there = np.concatenate([np.zeros(10), np.linspace(0, 1, 41), np.ones(30)])
    ramp = np.concatenate([there, there[::-1][1:]])[:, None, None]   # out and back
    return s, g, s.start[None] + ramp * (goal - s.start)[None]

def test_refine_windows_keeps_the_clearances_of_what_it_returns():
    """What a window refinement hands on (``clearance``, which the next try takes
    instead of measuring the field again) is what measuring its knots gives."""
    s, g, q = _swap_out_and_back()
    assert (clearances(s.positioners, q, g.pairs) < 0).any()
    st = RefineSettings()
    first = refine_windows(s.positioners, g, q, st, pad=10, rounds=1)
    assert not np.array_equal(first.q, q)
    cut = exact_rows_below(st)
    np.testing.assert_array_equal(first.clearance, clearances(s.positioners, first.q, g.pairs,
                                                              cut))
    again = refine_windows(s.positioners, g, first.q, st, pad=10, clear=first.clearance)
    fresh = refine_windows(s.positioners, g, first.q, st, pad=10)
    np.testing.assert_array_equal(again.q, fresh.q)

@pytest.mark.parametrize("patient_last", [True, False])
def test_only_a_patient_last_round_of_a_hasty_refinement_is_patient(monkeypatch, patient_last):
    """A hasty window refinement whose windows stay in collision: its rounds give
    up where they stall (and do not widen deep groups after the first), but for
    the last round, unless it is hasty throughout."""
    import planner.optimise.refine as module
    s = load_scenario(SCENARIOS / "swap-2.json")
    g = neighbour_graph(s.positioners)
    goal, _ = resolve_goals(s, check(s, g), g)
    k = np.concatenate([np.zeros(60), np.linspace(0, 1, 61), np.ones(60)])[:, None, None]
    q = s.start[None] + k * (goal - s.start)[None]      # one collision: one window a round
    seen = []

    def stuck(pos, graph, q, st, step_max, hold, clear, widen, workers, patient, widen_deep):
        seen.append((patient, widen_deep))
        return module.RefineResult(q, False, (2,), 1, float(clear.min()), 0.0, clear)
    monkeypatch.setattr(module, "refine", stuck)
    r = refine_windows(s.positioners, g, q, pad=10, hasty=True, patient_last=patient_last)
    assert not r.ok
    assert seen[:2] == [(False, True), (False, False)] and len(seen) == 3
    assert seen[2] == ((True, True) if patient_last else (False, False))


def test_refine_windows_in_worker_processes_match_one_after_another():
    """Two swaps, one early and one late in the grid: the two windows refined by
    two worker processes give what refining them one after another gives."""
    s, g, q = _swap_out_and_back()
    clear = clearances(s.positioners, q, g.pairs)
    assert len(np.unique(np.flatnonzero((clear < 0).any(axis=1)) // 80)) == 2
    alone = refine_windows(s.positioners, g, q, pad=10)
    with Workers(2) as workers:
        side_by_side = refine_windows(s.positioners, g, q, pad=10, workers=workers)
        assert workers.executor is not None, "no worker process ran"
    assert alone.ok and side_by_side.ok
    np.testing.assert_array_equal(alone.q, side_by_side.q)


def test_slow_down_shortens_the_retimed_motion_and_keeps_clearance():
    """A refined swap whose steps exceed a tighter step limit: slow_down spreads
    the motion so that retiming to that limit gives a shorter motion, the ends and
    the clearances kept (and the table still verifies)."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    pos = s.positioners
    g = neighbour_graph(pos)
    goal, _ = resolve_goals(s, check(s, g), g)
    k = np.linspace(0, 1, 60)[:, None, None] ** 2     # slow start, fast finish
    warm = s.start[None] + k * (goal - s.start)[None]
    q = refine(pos, g, warm).q
    step = 0.5 * np.abs(np.diff(q, axis=0)).max(axis=0)               # (N, 2): half the peak
    slowed, rows, qps = slow_down(pos, g, q, step)
    assert rows == 2 and qps >= 1
    np.testing.assert_array_equal(slowed[[0, -1]], q[[0, -1]])
    assert clearances(pos, slowed, g.pairs).min() >= 0
    ratio = lambda x: np.maximum((np.abs(np.diff(x, axis=0)) / step).max(axis=(1, 2)), 1).sum()  # noqa: E731
    assert ratio(slowed) < ratio(q) - 1
    table = table_from_grid(pos.ids, knot_times(pos, slowed), slowed)
    assert verify(s, table).ok
    unchanged, rows, qps = slow_down(pos, g, slowed, np.full_like(step, 360.0))
    assert rows == 0 and qps == 0 and unchanged is slowed


def test_smooth_lowers_second_differences_over_the_limit_and_keeps_clearance():
    """A refined swap whose second differences exceed a tighter limit: smooth
    brings them down, the ends, the steps and the clearances kept (the table
    still verifies); nothing to do below the limit."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    pos = s.positioners
    g = neighbour_graph(pos)
    goal, _ = resolve_goals(s, check(s, g), g)
    k = np.linspace(0, 1, 60)[:, None, None] ** 2     # slow start, fast finish
    q = refine(pos, g, s.start[None] + k * (goal - s.start)[None]).q
    accel = 0.5 * np.abs(np.diff(q, n=2, axis=0)).max(axis=0)        # (N, 2): half the peak
    step = np.abs(np.diff(q, axis=0)).max(axis=0) + 1e-6
    smoothed, rows, qps = smooth(pos, g, q, accel, step)
    assert rows == 2 and qps >= 1
    assert excess_rows(smoothed, accel).sum() < 0.5 * excess_rows(q, accel).sum()
    np.testing.assert_array_equal(smoothed[[0, -1]], q[[0, -1]])
    assert np.abs(np.diff(smoothed, axis=0)).max(axis=0).max() <= step.max() * (1 + 1e-2)
    assert clearances(pos, smoothed, g.pairs).min() >= min(0.0, clearances(pos, q, g.pairs).min())
    assert verify(s, table_from_grid(pos.ids, knot_times(pos, smoothed), smoothed)).ok
    unchanged, rows, qps = smooth(pos, g, smoothed, np.full_like(accel, 360.0), step)
    assert rows == 0 and qps == 0 and unchanged is smoothed


@pytest.mark.parametrize("stencil,order", [(STEP, 1), (SECOND, 2)])
def test_difference_rows_bound_the_steps_and_second_differences(stencil, order):
    """The rows applied to the interior knots, with the fixed ends folded into the
    bounds, give each difference's slack to its bound on either side."""
    rng = np.random.default_rng(3)
    qg = rng.random((9, 3, 2)) * 300.0
    bound = rng.random((3, 2))
    a_mat, lo, hi = difference_rows(qg, stencil, bound)
    x = qg[1:-1].reshape(-1)
    diff = np.diff(qg, n=order, axis=0).reshape(-1)
    lim = np.tile(bound.reshape(-1), len(qg) - order)
    np.testing.assert_allclose(a_mat @ x - lo, diff + lim, atol=1e-9)
    np.testing.assert_allclose(hi - a_mat @ x, lim - diff, atol=1e-9)


@pytest.mark.parametrize("widen_deep", [True, False])
def test_a_hasty_group_deep_in_collision_is_widened_only_where_allowed(widen_deep):
    from planner.model.motion import TimingSettings, synchronous_segment
    from planner.optimise.scp import refine_group
    s = load_scenario(SCENARIOS / "swap-2.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    _, q = synchronous_segment(s.positioners, s.start, goal, TimingSettings())
    assert clearances(s.positioners, q, graph.pairs).min() < -RefineSettings().stall_depth_mm
    # one QP cannot pull the crossing arms apart: the narrow group ends deep
    out = refine_group(s.positioners, graph, q, np.array([0, 1]), RefineSettings(iterations=1),
                      None, 1, can_widen=True, patient=False, widen_deep=widen_deep)
    assert not out.ok and out.widened is widen_deep
    assert out.iterations == (2 if widen_deep else 1)


def test_a_window_problem_holds_the_positioners_in_collision_and_three_hops():
    import sys

    from planner.model.generate import GenerateSettings, generate
    module = sys.modules["planner.optimise.refine"]
    s = generate(GenerateSettings("sdss5", 300, seed=2))
    g = neighbour_graph(s.positioners, s.fiducials)
    q = np.repeat(s.start[None], 5, axis=0)
    clear = np.full((9, len(g.pairs)), 3.0)
    clear[4, 7] = -1.0                      # one pair in collision at knot 2
    cut = module.window_cut(s.positioners, g, q, clear, 1, 3, None, RefineSettings().window_hops)
    crossed = g.pairs[7]
    rows = crossed
    for _ in range(3):
        rows = g.with_neighbours(rows)
    assert np.array_equal(cut.rows, rows) and len(rows) < s.n
    assert np.array_equal(cut.rows[cut.graph.pairs], g.pairs[cut.pair_index])
    # Only pairs with a positioner in collision seed groups; the rest read as clear.
    seeds = np.isin(g.pairs[cut.pair_index], crossed).any(axis=1)
    assert np.isfinite(cut.clear[:, seeds]).all() and np.isinf(cut.clear[:, ~seeds]).all()
    assert np.array_equal(cut.measured(cut.clear), clear[2:7, cut.pair_index])


def test_slow_down_and_smooth_give_the_same_plan_in_workers():
    """Two positioners far apart are two groups: each is refined on its own cut of
    the field, and the workers give what one process gives (not run there when
    there is one group)."""
    s = load_scenario(SCENARIOS / "sdss5-0500.json")
    pos = s.positioners
    g = neighbour_graph(pos)
    rows = np.array([0, int(np.argmax(np.linalg.norm(pos.base - pos.base[0], axis=1)))])
    k = np.linspace(0, 1, 40)[:, None]
    q = np.repeat(s.start[None], len(k), axis=0)
    # One fast at the finish, the other at the start.
    q[:, rows[0]] += k ** 2 * [60.0, -40.0]
    q[:, rows[1]] += (1 - (1 - k) ** 2) * [90.0, -60.0]
    accel = np.full((pos.n, 2), 360.0)
    accel[rows] = 0.5 * np.abs(np.diff(q[:, rows], n=2, axis=0)).max(axis=0)
    step = np.full((pos.n, 2), 360.0)
    step[rows] = 0.5 * np.abs(np.diff(q[:, rows], axis=0)).max(axis=0)
    for fn, limits in ((smooth, (accel, step + 360.0)), (slow_down, (step,))):
        alone, count, qps = fn(pos, g, q, *limits)
        with Workers(2) as workers:
            side, count2, qps2 = fn(pos, g, q, *limits, workers=workers)
            assert workers.executor is not None, "no worker process ran"
        assert count == count2 == 2 and qps == qps2 >= 2
        np.testing.assert_array_equal(alone, side)
        others = np.setdiff1d(np.arange(pos.n), rows)
        np.testing.assert_array_equal(side[:, others], q[:, others])
        assert not np.array_equal(side[:, rows], q[:, rows])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_each_groups_floor_is_the_largest_ratio_outside_it(seed):
    """slow_down's floors, found once from each interval's largest ratios, are
    what the rows outside each group give (ties and groups of any size)."""
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(1, 30)), int(rng.integers(1, 10))
    ratio = rng.choice([0.5, 1.0, 2.0, 3.0], size=(k, n)) if seed % 2 else rng.uniform(0, 3, (k, n))
    rows = rng.permutation(n)[:int(rng.integers(1, n + 1))]
    groups = [np.sort(g) for g in np.array_split(rows, int(rng.integers(1, len(rows) + 1)))]
    for group, floor in zip(groups, knot_floors(ratio, groups), strict=True):
        others = np.setdiff1d(np.arange(n), group)
        np.testing.assert_array_equal(
            floor, np.maximum(ratio[:, others].max(axis=1, initial=0.0), 1.0))
