"""Tiled scheduling: the cut, and a schedule from tiles that checks every pair."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import check
from planner.model.generate import GenerateSettings, generate
from planner.model.geometry import forward_kinematics, pair_clearance
from planner.model.motion import lower_bound_s
from planner.model.neighbours import neighbour_graph
from planner.pipeline.goals import resolve_goals
from planner.search.settings import ScheduleSettings
from planner.search.tiles import schedule_tiled, tile_count, tile_rows


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 400), st.integers(1, 9), st.integers(0, 2**32 - 1))
def test_tiles_cover_every_row_once_in_near_equal_compact_pieces(n, count, seed):
    base = np.random.default_rng(seed).uniform(-300.0, 300.0, (n, 2))
    tiles = tile_rows(base, count)
    assert len(tiles) == min(count, n)
    rows = np.concatenate(tiles)
    assert np.array_equal(np.sort(rows), np.arange(n))
    sizes = [len(t) for t in tiles]
    assert max(sizes) - min(sizes) <= 1


def test_tiles_are_cut_across_the_longer_side():
    base = np.column_stack([np.arange(100.0), np.zeros(100)])     # a row along x
    left, right = tile_rows(base, 2)
    assert base[left, 0].max() < base[right, 0].min()


def test_small_fields_are_not_cut_and_large_ones_are():
    size = ScheduleSettings().tile_size
    assert tile_count(500, size) == 1 and tile_count(1_999, size) == 1
    assert tile_count(10_000, size) == 10


@given(st.integers(2_000, 40_000))
def test_a_cut_field_has_an_even_count_of_tiles_of_about_tile_size(n):
    size = ScheduleSettings().tile_size
    count = tile_count(n, size)
    assert count % 2 == 0 and count >= 2
    assert abs(n / count - size) <= size / 2


def test_a_schedule_from_tiles_checks_the_seams():
    """Four tiles scheduled on their own, then the whole field: no two arms of
    different tiles are left closer than the margin at the samples."""
    s = generate(GenerateSettings("sdss5", 160, seed=3))
    g = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    bound = lower_bound_s(s.positioners, s.start, goal)
    runs = [schedule_tiled(s.positioners, g, s.fiducials, s.start, goal, bound,
                           ScheduleSettings(workers=w, tile_size=40)) for w in (1, 2)]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)   # workers change nothing
    r = runs[0]
    assert r.converged
    np.testing.assert_allclose(r.q[-1], goal, atol=1e-9)
    elbow, tip = forward_kinematics(s.positioners, r.q)
    clear = pair_clearance(s.positioners, elbow, tip, g.pairs)
    ends = [pair_clearance(s.positioners, *forward_kinematics(s.positioners, q), g.pairs)
            for q in (s.start, goal)]
    need = np.minimum(0.1, np.minimum(*ends)) - 1e-6
    assert (clear >= need).all()
