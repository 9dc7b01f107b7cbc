"""Geometry: FK/IK round trips, the Jacobian against finite differences, segment
distances against brute force, the neighbour graph against all pairs."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from planner.model.generate import PRESETS, hex_layout, positioners_for
from planner.model.geometry import (
    forward_kinematics,
    inverse_kinematics,
    pair_distance_bounded,
    point_segment_distance,
    segment_distance,
    tip_jacobian,
    wrap_into_range,
)
from planner.model.neighbours import neighbour_graph, swept_radius
from planner.model.scenario import Fiducials, Positioners


def one_positioner(la=8.0, lb=17.0, offset=0.0, beta_range=(0.0, 180.0),
                   alpha_range=(0.0, 360.0)) -> Positioners:
    return Positioners(ids=np.array([0]), base=np.array([[3.0, -2.0]]),
                       alpha_offset=np.array([offset]), l_alpha=np.array([la]),
                       l_beta=np.array([lb]), buffer=np.array([1.0]),
                       alpha_range=np.array([alpha_range]), beta_range=np.array([beta_range]),
                       vmax=np.ones((1, 2)), amax=np.ones((1, 2)), jmax=np.ones((1, 2)))


lengths = st.floats(1.0, 20.0)
angles = st.floats(-720.0, 720.0)


@settings(max_examples=300, deadline=None)
@given(la=lengths, lb=lengths, alpha=st.floats(0.0, 360.0), beta=st.floats(-180.0, 180.0),
       offset=st.floats(-90.0, 90.0))
def test_fk_ik_round_trip(la, lb, alpha, beta, offset):
    pos = one_positioner(la, lb, offset, beta_range=(-180.0, 180.0))
    q = np.array([[alpha, beta]])
    _, tip = forward_kinematics(pos, q)
    ik = inverse_kinematics(pos, tip)
    assert ik.reachable[0]
    # Every allowed branch puts the tip back on the target...
    for b in np.flatnonzero(ik.allowed[0]):
        _, tip2 = forward_kinematics(pos, ik.q[:, b])
        np.testing.assert_allclose(tip2, tip, atol=1e-7)
    # ...and one of them is the pose we started from (up to a 360-degree turn).
    dq = (ik.q[0] - q[0] + 180.0) % 360.0 - 180.0
    close = np.all(np.abs(dq) < 1e-5, axis=1) | (np.abs(np.sin(np.radians(beta))) < 1e-6)
    assert close[ik.allowed[0]].any() or min(la, lb) / max(la, lb) < 1e-3


def test_ik_branches_filtered_by_ranges():
    pos = one_positioner(8.0, 17.0, beta_range=(0.0, 180.0))
    _, tip = forward_kinematics(pos, np.array([[40.0, 60.0]]))
    ik = inverse_kinematics(pos, tip)
    assert ik.allowed[0].tolist() == [True, False]
    np.testing.assert_allclose(ik.q[0, 0], [40.0, 60.0], atol=1e-9)
    wide = one_positioner(8.0, 17.0, beta_range=(-180.0, 180.0))
    assert inverse_kinematics(wide, tip).allowed[0].tolist() == [True, True]


def test_ik_out_of_annulus():
    pos = one_positioner(8.0, 17.0)
    for r in (8.9, 25.01):
        xy = pos.base + np.array([[r, 0.0]])
        ik = inverse_kinematics(pos, xy)
        assert not ik.in_annulus[0] and not ik.reachable[0]
    assert inverse_kinematics(pos, pos.base + np.array([[25.0, 0.0]])).allowed[0].tolist() \
        == [True, False]


def test_wrap_into_range_prefers_near():
    wrapped, ok = wrap_into_range(np.array([10.0, 10.0, 400.0]), np.array([0.0, 0.0, 0.0]),
                                  np.array([360.0, 360.0, 20.0]), np.array([0.0, 359.0, 0.0]))
    assert ok.tolist() == [True, True, False]
    assert wrapped[:2].tolist() == [10.0, 10.0]
    w2, _ = wrap_into_range(np.array([0.0]), np.array([0.0]), np.array([360.0]), np.array([350.0]))
    assert w2[0] == 360.0


@settings(max_examples=100, deadline=None)
@given(alpha=angles, beta=angles, offset=st.floats(-180, 180))
def test_jacobian_matches_finite_differences(alpha, beta, offset):
    pos = one_positioner(7.4, 15.0, offset)
    q = np.array([[alpha, beta]])
    jac = tip_jacobian(pos, q)[0]
    h = 1e-5
    for joint in range(2):
        dq = np.zeros((1, 2))
        dq[0, joint] = h
        fd = (forward_kinematics(pos, q + dq)[1] - forward_kinematics(pos, q - dq)[1]) / (2 * h)
        np.testing.assert_allclose(jac[:, joint], fd[0], atol=1e-6)


def _brute_segment_distance(p0, p1, q0, q1, k=401):
    s = np.linspace(0, 1, k)
    a = p0 + s[:, None] * (p1 - p0)
    b = q0 + s[:, None] * (q1 - q0)
    return np.min(np.linalg.norm(a[:, None] - b[None], axis=2))


coords = st.floats(-20.0, 20.0)
points = st.tuples(coords, coords).map(np.array)


@settings(max_examples=300, deadline=None)
@given(p0=points, p1=points, q0=points, q1=points)
@example(p0=np.array([0.0, 0.0]), p1=np.array([0.0, 1.0]), q0=np.array([0.0, 6.0]),
         q1=np.array([5.960464477539063e-08, 0.0]))  # nearly parallel: once 1e-8 mm off
def test_segment_distance_against_brute_force(p0, p1, q0, q1):
    d = segment_distance(p0, p1, q0, q1)
    brute = _brute_segment_distance(p0, p1, q0, q1)
    # Sampling overestimates by at most half a sample spacing of both segments.
    tol = (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0)) / 400 + 1e-9
    # Touching or crossing segments: the closed form may report ~1e-8 mm where
    # the brute force finds exactly 0 (seen on a random CI run); 1e-7 mm is far
    # below any buffer or margin.
    assert d <= brute + 1e-7
    assert d >= brute - tol


@settings(max_examples=200, deadline=None)
@given(p=points, a=points, b=points)
def test_point_segment_distance_against_brute_force(p, a, b):
    d = point_segment_distance(p, a, b)
    s = np.linspace(0, 1, 2001)
    brute = np.min(np.linalg.norm(a + s[:, None] * (b - a) - p, axis=1))
    assert brute - np.linalg.norm(b - a) / 2000 - 1e-9 <= d <= brute + 1e-9


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cutoff=st.floats(0.0, 30.0))
def test_bounded_pair_distance_exact_below_cutoff(seed, cutoff):
    # Over samples (T, N, 2): exact where below the cutoff, else a lower bound >= it.
    rng = np.random.default_rng(seed)
    elbow = rng.uniform(-30, 30, (5, 6, 2))
    tip = elbow + rng.uniform(-15, 15, (5, 6, 2))
    pairs = np.array([(a, b) for a in range(6) for b in range(a + 1, 6)])
    d, exact = pair_distance_bounded(elbow, tip, pairs, cutoff)
    true = segment_distance(elbow[:, pairs[:, 0]], tip[:, pairs[:, 0]],
                            elbow[:, pairs[:, 1]], tip[:, pairs[:, 1]])
    assert d.shape == exact.shape == (5, len(pairs))
    np.testing.assert_allclose(d[exact], true[exact], atol=1e-12)
    assert exact[true < cutoff].all()    # the bound is below the true distance
    assert np.all(d[~exact] >= cutoff - 1e-12) and np.all(d[~exact] <= true[~exact] + 1e-9)


def test_segment_distance_known_cases():
    z = np.zeros(2)
    # Crossing segments: distance 0; parallel offset by 3; degenerate point vs segment.
    assert segment_distance(np.array([-1.0, 0]), np.array([1.0, 0]),
                            np.array([0, -1.0]), np.array([0, 1.0])) == 0.0
    assert segment_distance(np.array([0.0, 0]), np.array([5.0, 0]),
                            np.array([1.0, 3]), np.array([4.0, 3])) == pytest.approx(3.0)
    assert segment_distance(z, z, np.array([3.0, -1]), np.array([3.0, 1])) == pytest.approx(3.0)
    assert segment_distance(z, z, np.array([3.0, 4]), np.array([3.0, 4])) == pytest.approx(5.0)
    # Vectorised over leading axes.
    p = np.zeros((4, 3, 2))
    assert segment_distance(p, p + 1, p + 2, p + 3).shape == (4, 3)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_neighbour_graph_matches_all_pairs(preset):
    pos = positioners_for(PRESETS[preset], hex_layout(150, PRESETS[preset].pitch))
    rng = np.random.default_rng(1)
    fid = Fiducials(xy=rng.uniform(-100, 100, (20, 2)), radius=rng.uniform(0.5, 2.0, 20))
    g = neighbour_graph(pos, fid)
    reach = swept_radius(pos)
    gap = np.linalg.norm(pos.base[:, None] - pos.base[None], axis=2)
    i, j = np.nonzero(np.triu(gap < reach[:, None] + reach[None], k=1))
    assert np.array_equal(g.pairs, np.column_stack([i, j]))
    fgap = np.linalg.norm(pos.base[:, None] - fid.xy[None], axis=2)
    fi, fk = np.nonzero(fgap < reach[:, None] + fid.radius[None])
    assert np.array_equal(g.fiducial_pairs, np.column_stack([fi, fk]))
    # CSR adjacency agrees with the pair list.
    for r in (0, 7, 149):
        expect = sorted(set(j[i == r]) | set(i[j == r]))
        assert g.neighbours(r).tolist() == expect
    assert g.degree.sum() == 2 * len(g.pairs)


@pytest.mark.parametrize("preset,expected", [("moons", 18), ("sdss5", 18), ("desi", 6),
                                             ("pfs", 6)])
def test_interior_degree(preset, expected):
    """MOONS/SDSS-V arms (reach ~ pitch) also touch the second hex ring (sqrt(3) and 2
    pitches away); DESI/PFS arms only touch the six nearest neighbours."""
    p = PRESETS[preset]
    g = neighbour_graph(positioners_for(p, hex_layout(61, p.pitch)))
    assert g.degree[0] == expected


def test_a_subgraph_is_the_graph_of_its_positioners_alone():
    from planner.model.generate import GenerateSettings, generate
    s = generate(GenerateSettings("sdss5", 200, seed=1))
    g = neighbour_graph(s.positioners, s.fiducials)
    rows = g.with_neighbours(g.with_neighbours(np.array([10, 150])))
    sub, index = g.subgraph(rows)
    alone = neighbour_graph(s.positioners.subset(rows), s.fiducials)
    for name in ("pairs", "indptr", "indices", "fiducial_pairs"):
        assert np.array_equal(getattr(sub, name), getattr(alone, name)), name
    assert np.array_equal(rows[sub.pairs], g.pairs[index])
