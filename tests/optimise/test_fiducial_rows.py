"""Fiducials in the refinement and in the goals: an arm whose straight move sweeps a
fiducial is bent round it by the SCP; the goals a plan aims at never overlap each
other or a fiducial, including the start poses of arms that stay home."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import GenerateSettings, check, generate
from planner.model.geometry import fiducial_clearance, forward_kinematics, pair_clearance
from planner.model.neighbours import neighbour_graph
from planner.model.scenario import Fiducials
from planner.optimise.clearance import sample_poses
from planner.optimise.scp import refine_group_once
from planner.optimise.settings import RefineSettings
from planner.pipeline.goals import resolve_goals


def _fiducial_clear(pos, graph, q):
    fid = graph.fiducials
    pairs = graph.fiducial_pairs
    poses = sample_poses(q, np.arange(2 * len(q) - 1), np.arange(pos.n))
    elbow, tip = forward_kinematics(pos, poses)
    return fiducial_clearance(pos, elbow, tip, fid.xy, fid.radius, pairs)


def test_the_refinement_bends_an_arm_round_a_fiducial_on_its_straight_move():
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=1, seed=0))
    pos = scenario.positioners
    start, goal = np.array([[10.0, 340.0]]), np.array([[170.0, 340.0]])
    k = np.linspace(0.0, 1.0, 81)[:, None, None]
    warm = start[None] + k * (goal - start)[None]
    # a fiducial where the tip passes halfway
    _, tip = forward_kinematics(pos, warm[40])
    radius = np.linalg.norm(tip[0] - pos.base[0])
    centre = pos.base[0] + (tip[0] - pos.base[0]) * (radius + 0.5) / radius
    fid = Fiducials(xy=centre[None], radius=np.array([1.0]))
    graph = neighbour_graph(pos, fid)
    assert len(graph.fiducial_pairs) == 1
    assert _fiducial_clear(pos, graph, warm).min() < -1.0     # the straight move hits it
    q, qps, ok, worst = refine_group_once(pos, graph, warm, np.array([0]), RefineSettings())
    assert ok and qps >= 1 and worst >= 0
    assert _fiducial_clear(pos, graph, q).min() >= 0
    np.testing.assert_array_equal(q[[0, -1]], warm[[0, -1]])
    # without the fiducial in the graph the refinement has nothing to do
    plain = neighbour_graph(pos)
    q2, qps2, ok2, _ = refine_group_once(pos, plain, warm, np.array([0]), RefineSettings())
    assert ok2 and qps2 == 0


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(7, 61), seed=st.integers(0, 10_000), vary=st.sampled_from([0.0, 0.05]))
def test_the_goals_overlap_neither_each_other_nor_a_fiducial(n, seed, vary):
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=n, seed=seed, vary=vary,
                                         fiducials=n))
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    goal, unreached = resolve_goals(scenario, check(scenario, graph), graph)
    elbow, tip = forward_kinematics(pos, goal)
    assert pair_clearance(pos, elbow, tip, graph.pairs).min(initial=np.inf) >= 0
    fid = scenario.fiducials
    moved = np.abs(goal - scenario.start).max(axis=1) > 0
    fc = fiducial_clearance(pos, elbow, tip, fid.xy, fid.radius, graph.fiducial_pairs)
    assert fc[moved[graph.fiducial_pairs[:, 0]]].min(initial=np.inf) >= 0
    # every positioner sent home with a target has a reason
    home = {int(pid) for pid in pos.ids[~moved]}
    targeted = {int(pos.ids[r]) for r in scenario.targets.index}
    assert {u.positioner for u in unreached} <= home & targeted


def test_an_arm_that_stays_home_takes_the_target_that_overlaps_it():
    """SDSS-V as built, varied, 500 robots, seed 3: positioner 215's target pose hits a
    fiducial, so it stays at its start, which 216's target pose overlaps."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=500, seed=3, vary=0.05,
                                         fiducials=60))
    graph = neighbour_graph(scenario.positioners, scenario.fiducials)
    checked = check(scenario, graph)
    kinds = {(p.positioner, p.kind) for p in checked.problems}
    assert (215, "fiducial_collision") in kinds and (216, "end_collision") in kinds
    _, unreached = resolve_goals(scenario, checked, graph)
    why = {u.positioner: u.detail for u in unreached}
    assert "215 at its start, where it stays" in why[216]
