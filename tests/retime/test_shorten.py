"""Path shortening before the retiming: detours cut where the line is clear,
kept where it is not; the kernel's skipping gives the answers of a sample-by-
sample check."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import one_at_a_time, strategy_from, three_doc
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.io.scenario_file import scenario_from_json
from planner.model.errors import SettingsError
from planner.model.geometry import (
    forward_kinematics,
    kernel_arms,
    kernel_fiducials,
    point_segment_distance,
    segment_distance,
)
from planner.model.neighbours import neighbour_graph
from planner.optimise.clearance import clearances
from planner.retime.shorten import ShortenSettings, clear_line, path_travel_s, shorten, variants_for


def _three():
    s = scenario_from_json(three_doc())
    return s, neighbour_graph(s.positioners, s.fiducials)


def _grid(start: np.ndarray, row: int, waypoints: list, per_leg: int = 20) -> np.ndarray:
    """(K, 3, 2): everyone resting on ``start`` but ``row``, which goes through
    ``waypoints`` in legs of ``per_leg`` knots."""
    legs = [np.asarray(a, float) + np.linspace(0, 1, per_leg + 1)[:-1, None]
            * (np.asarray(b, float) - np.asarray(a, float))
            for a, b in zip(waypoints[:-1], waypoints[1:], strict=True)]
    path = np.concatenate(legs + [np.asarray(waypoints[-1:], float)])
    q = np.repeat(start[None], len(path), axis=0)
    q[:, row] = path
    return q


def _dense(q: np.ndarray, n: int = 50) -> np.ndarray:
    f = np.linspace(0, 1, n + 1)[:-1, None, None]
    return np.concatenate([a + f * (b - a) for a, b in zip(q[:-1], q[1:], strict=True)] + [q[-1:]])


def test_a_detour_in_free_space_becomes_one_line():
    """A folded positioner turning 0 -> 90 -> 30 -> 60 deg in alpha, nobody
    near: one straight 0 -> 60 turn, at a third of the travel; the others and
    the grid's shape untouched."""
    s, g = _three()
    q = _grid(s.start, 1, [[0, 180], [90, 180], [30, 180], [60, 180]])
    times = np.arange(len(q)) * 0.1
    r = shorten(s.positioners, g, s.fiducials, times, q)
    assert r.q.shape == q.shape and r.shortcuts >= 1
    np.testing.assert_array_equal(r.q[:, [0, 2]], q[:, [0, 2]])
    np.testing.assert_array_equal(r.q[[0, -1]], q[[0, -1]])
    assert np.all(np.diff(r.q[:, 1, 0]) >= -1e-12)        # never turns back
    assert r.travel_s[1] == pytest.approx(60 / 16.7)
    assert r.travel_before_s[1] == pytest.approx(180 / 16.7)


def test_a_detour_around_a_neighbour_is_not_cut_through_it():
    """(0, 60) -> (30, 180) -> (150, 90) beside a neighbour folded at alpha 0:
    the straight line collides, so what is taken of it stays clear."""
    s, g = _three()
    start = s.start.copy()
    waypoints = [[0, 60], [30, 180], [150, 90]]
    q = _grid(start, 1, waypoints)
    straight = _grid(start, 1, [waypoints[0], waypoints[-1]])
    assert clearances(s.positioners, _dense(straight), g.pairs).min() < -1
    before = clearances(s.positioners, _dense(q), g.pairs).min()
    assert before > 0.5
    r = shorten(s.positioners, g, s.fiducials, np.arange(len(q)) * 0.1, q)
    assert clearances(s.positioners, _dense(r.q), g.pairs).min() >= min(0.1, before) - 0.05
    assert r.travel_s[1] <= r.travel_before_s[1] + 1e-12
    np.testing.assert_array_equal(r.q[[0, -1]], q[[0, -1]])


def _reference_clear(s, g, q, i, a, b, line, margin, step):
    """The sample-by-sample check that ``clear_line`` skips through: the same
    samples, every neighbour and fiducial at each."""
    pos = s.positioners
    nb = g.neighbours(i)
    fids = g.fiducial_pairs[g.fiducial_pairs[:, 0] == i, 1]
    for k in range(a, b):
        moves = [np.abs(line[k + 1 - a] - line[k - a]).max(), np.abs(q[k + 1, i] - q[k, i]).max()]
        moves += [np.abs(q[k + 1, j] - q[k, j]).max() for j in nb]
        m = max(1, math.ceil(max(moves) / step))
        for sample in range(1 if k == a else 0, m + 1 if k == b - 1 else m):
            f = sample / m
            now = q[k] + f * (q[k + 1] - q[k])
            new = now.copy()
            new[i] = line[k - a] + f * (line[k + 1 - a] - line[k - a])
            e_new, t_new = forward_kinematics(pos, new)
            e_old, t_old = forward_kinematics(pos, now)
            for j in nb:
                both = pos.buffer[i] + pos.buffer[j]
                dn = segment_distance(e_new[i], t_new[i], e_new[j], t_new[j]) - both
                do = segment_distance(e_old[i], t_old[i], e_old[j], t_old[j]) - both
                if dn < min(margin, max(do, 0.0)):
                    return False
            for f_row in fids:
                gap = pos.buffer[i] + s.fiducials.radius[f_row]
                dn = point_segment_distance(s.fiducials.xy[f_row], e_new[i], t_new[i]) - gap
                do = point_segment_distance(s.fiducials.xy[f_row], e_old[i], t_old[i]) - gap
                if dn < min(margin, max(do, 0.0)):
                    return False
    return True


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 360), st.floats(0, 180)), min_size=3, max_size=3),
       st.lists(st.tuples(st.floats(0, 360), st.floats(0, 180)), min_size=2, max_size=2),
       st.floats(0.0, 3.0))
def test_the_skipping_check_agrees_with_every_sample(path, line_ends, margin):
    """``clear_line`` (neighbours and fiducials looked at again only once the slack
    they had may be used up) against the check of every sample, on random
    motions of the middle positioner and its neighbours."""
    s, g = _three()
    pos = s.positioners
    q = _grid(s.start, 1, [list(p) for p in path], per_leg=6)
    q[:, 0, 0] = np.linspace(0, 120, len(q))            # a neighbour on the move
    a, b = 2, len(q) - 3
    line = np.asarray(line_ends[0]) + np.linspace(0, 1, b - a + 1)[:, None] * (
        np.asarray(line_ends[1]) - np.asarray(line_ends[0]))
    geo = kernel_arms(pos)
    fid = kernel_fiducials(s.fiducials.xy, s.fiducials.radius)
    fids = g.fiducial_pairs[g.fiducial_pairs[:, 0] == 1, 1].astype(np.int64)
    got = clear_line(q, 1, a, b, g.neighbours(1).astype(np.int64), geo, fids, fid, margin, 2.0,
                 line)
    assert got == _reference_clear(s, g, q, 1, a, b, line, margin, 2.0)


def test_path_travel_is_the_slower_joint_segment_by_segment():
    s, _ = _three()
    q = np.zeros((3, 3, 2))
    q[1, 0] = [16.7, 0.0]            # 1 s of alpha
    q[2, 0] = [16.7, 45.0]           # 2 s of beta
    np.testing.assert_allclose(path_travel_s(s.positioners, q), [3.0, 0.0, 0.0])


def test_settings_are_checked():
    with pytest.raises(SettingsError, match="passes"):
        ShortenSettings(passes=0)
    with pytest.raises(SettingsError):
        ShortenSettings(sample_deg=0.0)


def test_the_variants_tried_fit_the_budget():
    st = ShortenSettings(budget=1_500_000)
    assert len(variants_for(st, 566, 1006)) == 2
    assert variants_for(st, 400, 300) == st.variants
    assert variants_for(ShortenSettings(budget=0), 10, 10) == st.variants[:1]
    assert variants_for(ShortenSettings(active=False), 10, 10) == ()
    with pytest.raises(SettingsError, match="variants"):
        ShortenSettings(variants=(("sideways",),))


def test_plan_keeps_the_shortened_retiming():
    """A plan in which each positioner, one after the other, first swings its
    folded arm 90 deg out and back and then goes straight to its goal: the
    retimed plan with its paths shortened (the swings cut) is verified and
    shorter than the retiming of its own paths (--no-shorten)."""
    from dataclasses import replace

    from planner import PlanSettings, PlanStatus, plan
    from planner.verification import verify
    s = scenario_from_json(three_doc())

    def swing_first(scenario, graph, goal, st):
        return one_at_a_time(scenario, goal, lambda i, here, to: [
            here + [90.0, 0.0], here, to]), "swing first"
    swing = [strategy_from("direct", swing_first)]
    from planner.optimise.mintime import MinTimeSettings
    # (the minimum-time stage, which comes after the retiming, is left out of both)
    st = replace(PlanSettings(), strategies=("direct",),
                 min_time=MinTimeSettings(active=False))
    own = plan(s, replace(st, shorten=ShortenSettings(active=False)), strategies=swing)
    short = plan(s, st, strategies=swing)
    record = next(a for a in short.attempts if a.strategy == "warp")
    assert short.status is PlanStatus.COMPLETE and verify(s, short.table).ok
    assert "kept: shortened" in record.detail
    assert short.makespan_s < own.makespan_s - 1.0, (short.makespan_s, own.makespan_s)
