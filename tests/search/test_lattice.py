"""The space-time lattice search: paths end on the goal within the limits, keep
clear of moving neighbours, and the latest-departure search leaves later."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import load_scenario
from planner.model.geometry import forward_kinematics, point_segment_distance, segment_distance
from planner.search.lattice import (
    LatticeSettings,
    Obstacles,
    latest_path,
    lattice_geometry,
    lattice_values,
    search_path,
)
from planner.search.lattice_kernels import piece_blocked, pose_blocked, rest_row

DT = 0.1


@pytest.fixture(scope="module")
def pair():
    """Two MOONS positioners of headon-2 (bases 25 mm apart)."""
    return load_scenario(SCENARIOS / "headon-2.json").positioners


def _obstacles(pos, q_other: np.ndarray, limit: float) -> Obstacles:
    """Row 1 moving along q_other (T, 2) as the only obstacle of row 0."""
    elbow, tip = forward_kinematics(pos, np.stack([q_other, q_other], axis=1))
    return Obstacles(elbow[:, 1:], tip[:, 1:], np.array([limit]), pos.l_beta[1:],
                     np.zeros((0, 2)), np.zeros(0))


def _clearance(pos, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    e, t = forward_kinematics(pos, np.stack([q0, q1], axis=1))
    return segment_distance(e[:, 0], t[:, 0], e[:, 1], t[:, 1])


def _assert_motion(pos, q: np.ndarray, start, goal) -> None:
    np.testing.assert_allclose(q[0], start, atol=1e-9)
    np.testing.assert_allclose(q[-1], goal, atol=1e-6)
    v = np.diff(q, axis=0) / DT
    a = np.diff(q, n=2, axis=0) / DT**2
    assert np.all(np.abs(v) <= pos.vmax[0] * (1 + 1e-9))
    assert np.all(np.abs(a) <= pos.amax[0] * (1 + 1e-6))
    lo, hi = pos.joint_range[0, :, 0], pos.joint_range[0, :, 1]
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)


def test_lattice_values_hold_the_extras_once():
    v = lattice_values(0.0, 180.0, 30.0, (45.0, 60.0, 180.0))
    assert list(v) == [0, 30, 45, 60, 90, 120, 150, 180]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_free_paths_reach_the_goal_within_the_limits(pair, seed):
    rng = np.random.default_rng(seed)
    lo, hi = pair.joint_range[0, :, 0], pair.joint_range[0, :, 1]
    start, goal = lo + rng.random(2) * (hi - lo), lo + rng.random(2) * (hi - lo)
    far = np.array([[0.0, 0.0]] * 400)              # the other arm straight away (33-50 mm)
    obs = _obstacles(pair, far, 0.0)
    path = search_path(pair, 0, start, goal, obs, DT, deadline=399, horizon=400)
    assert path is not None
    _assert_motion(pair, path.q, start, goal)
    assert path.end_s <= 399 * DT and path.start_s <= path.end_s
    late = latest_path(pair, 0, start, goal, obs, DT, deadline=399, horizon=400)
    assert late is not None and late.start_s >= path.start_s
    _assert_motion(pair, late.q, start, goal)


def test_a_sweeping_neighbour_is_avoided_or_waited_for(pair):
    """Row 1 sweeps across row 0's straight path for the first 12 s, then folds
    away: the path keeps the clearance at every sample."""
    horizon = 400
    t = np.arange(horizon) * DT
    sweep = np.column_stack([180.0 + 40.0 * np.sin(t * 0.5), np.full(horizon, 60.0)])
    sweep[t > 12.0] = [0.0, 0.0]                    # then straight away from row 0
    start, goal = np.array([0.0, 180.0]), np.array([0.0, 10.0])
    limit = 1.0 + pair.buffer[0] + pair.buffer[1]
    obs = _obstacles(pair, sweep, limit)
    straight = start + np.clip(t / 8.0, 0, 1)[:, None] * (goal - start)
    assert _clearance(pair, straight, sweep).min() < limit      # the line would collide
    for find in (search_path, latest_path):
        path = find(pair, 0, start, goal, obs, DT, deadline=horizon - 1, horizon=horizon,
                    settings=LatticeSettings(max_expansions=1000))
        assert path is not None
        assert _clearance(pair, path.q, sweep).min() >= limit - 1e-9
        _assert_motion(pair, path.q, start, goal)


def test_no_path_when_the_goal_stays_blocked(pair):
    horizon = 200
    goal = np.array([0.0, 10.0])
    # the other arm rests folded (17-34 mm) forever, 3 mm from row 0's goal tip
    e, tip = forward_kinematics(pair, np.array([[0.0, 180.0], [180.0, 180.0]]))
    obs = Obstacles(np.repeat(e[None, 1:], horizon, 0), np.repeat(tip[None, 1:], horizon, 0),
                    np.array([5.0]), pair.l_beta[1:], np.zeros((0, 2)), np.zeros(0))
    assert search_path(pair, 0, np.array([0.0, 180.0]), goal, obs, DT, horizon - 1,
                       horizon) is None


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_pose_is_blocked_where_the_distances_say(pair, seed):
    """The compiled pose test against numpy's distances: to each neighbour's arm at
    that step (the last step's after the obstacles end), and to fiducials."""
    rng = np.random.default_rng(seed)
    steps = 6
    q_other = np.column_stack([rng.uniform(0, 360, steps), rng.uniform(0, 180, steps)])
    obs = _obstacles(pair, q_other, float(rng.uniform(0.5, 8.0)))
    fid = pair.base[0] + rng.uniform(-25.0, 25.0, (3, 2))
    obs = Obstacles(obs.elbow, obs.tip, obs.limit, obs.l_beta, fid, rng.uniform(1.0, 4.0, 3))
    geo = lattice_geometry(pair, 0, obs)
    for _ in range(10):
        q = np.array([rng.uniform(0, 360), rng.uniform(0, 180)])
        k = int(rng.integers(0, steps + 3))
        e, t = forward_kinematics(pair, np.stack([q, q_other[min(k, steps - 1)]]))
        near = segment_distance(e[0], t[0], e[1], t[1]) < obs.limit[0]
        near |= bool((point_segment_distance(fid, e[0], t[0]) < obs.fid_limit).any())
        assert pose_blocked(geo, q[0], q[1], k) == near


def _resting_sweep(rng, steps: int) -> np.ndarray:
    """(T, 2) deg: a neighbour that rests, turns, rests, turns and rests."""
    ramp = np.interp(np.arange(steps), np.sort(rng.integers(0, steps, 4)), [0, 0.5, 0.5, 1])
    return np.column_stack([rng.uniform(0, 360) + rng.uniform(-120, 120) * ramp,
                            rng.uniform(0, 180) + rng.uniform(-90, 90) * ramp]) % [360, 180]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_skipping_pieces_and_rests_sees_what_every_step_shows(pair, seed):
    """The piece test skips the steps at which neither arm can have used up the
    slack, and a rest's clear step marks those after it: both answer what the
    pose test at every step answers, among a neighbour that rests and moves;
    the piece test the same again from other start steps with the arm samples
    it kept."""
    rng = np.random.default_rng(seed)
    steps = 80
    obs = _obstacles(pair, _resting_sweep(rng, steps), float(rng.uniform(0.5, 6.0)))
    geo = lattice_geometry(pair, 0, obs)
    grid = np.column_stack([rng.uniform(0, 360, 8), rng.uniform(0, 180, 8)])
    bank = np.concatenate([np.zeros(3), np.sort(rng.uniform(0, 1, 60)), np.ones(3)])
    for w in range(0, 8, 2):          # four pieces, waypoint w to w + 1
        t = w + 1
        arms, known = np.empty((len(bank), 4)), np.zeros(len(bank), dtype=bool)
        for k0 in rng.integers(0, steps, 3):
            poses = grid[w] + bank[:, None] * (grid[t] - grid[w])
            every = any(pose_blocked(geo, qa, qb, k0 + j) for j, (qa, qb) in enumerate(poses))
            assert piece_blocked(geo, grid, bank, 0, len(bank), w, t, int(k0), arms, known,
                                  0) == every
    for w in range(2):
        rest = np.zeros((8, steps + 5), dtype=np.int8)
        expect = [not pose_blocked(geo, grid[w, 0], grid[w, 1], k) for k in range(steps + 5)]
        assert rest_row(geo, grid, rest, w).tolist() == expect
