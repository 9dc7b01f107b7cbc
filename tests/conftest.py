"""Shared fixtures: a small valid scenario document to mutate in tests."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

ROBOT = {"l_alpha": 8.0, "l_beta": 17.0, "alpha_range": [0.0, 360.0], "beta_range": [0.0, 180.0],
         "collision_buffer": 2.5, "alpha_vmax": 16.7, "beta_vmax": 22.5,
         "alpha_amax": 45.0, "beta_amax": 45.0, "alpha_jmax": 180.0, "beta_jmax": 180.0}


def three_doc() -> dict:
    """Three MOONS positioners in a row, 25 mm apart, folded, one target each far
    from the others (feasible)."""
    return copy.deepcopy({
        "format": "fiberpos-scenario/1", "name": "three",
        "robot": ROBOT,
        "positioners": [
            {"id": 10, "x": 0.0, "y": 0.0, "alpha0": 0.0, "beta0": 180.0},
            {"id": 11, "x": 25.0, "y": 0.0, "alpha0": 0.0, "beta0": 180.0},
            {"id": 12, "x": 50.0, "y": 0.0, "alpha0": 0.0, "beta0": 180.0},
        ],
        "targets": [
            {"positioner": 10, "x": -10.0, "y": 15.0},
            {"positioner": 11, "x": 25.0, "y": 20.0, "priority": 2.0},
            {"positioner": 12, "x": 60.0, "y": -15.0},
        ],
        "fiducials": [{"x": 25.0, "y": -40.0, "radius": 1.5}],
        "parameters": {"lambda1": 1.0, "lambda2": 0.05, "lambda3": 0.03, "D": None, "d": None},
    })


def one_at_a_time(scenario, goal, legs, knots_per_leg: int = 20):
    """A command table in which the positioners move one after the other, each
    through ``legs(i, pose, goal_i)`` (its poses to go through, in order) in
    straight joint-space ramps of ``knots_per_leg`` knots, timed by
    :func:`planner.refine.knot_times`."""
    import numpy as np

    from planner.io.export import table_from_grid
    from planner.optimise.refine import knot_times
    ramp = np.linspace(0.0, 1.0, knots_per_leg + 1)[1:, None]
    knots = [scenario.start]
    for i in range(scenario.n):
        for to in legs(i, knots[-1][i].copy(), goal[i]):
            q = np.repeat(knots[-1][None], len(ramp), axis=0)
            q[:, i] = knots[-1][i] + ramp * (to - knots[-1][i])
            knots.extend(q)
    grid = np.array(knots)
    return table_from_grid(scenario.positioners.ids, knot_times(scenario.positioners, grid), grid)


@pytest.fixture
def doc() -> dict:
    return three_doc()


@pytest.fixture
def write(tmp_path):
    """write(doc_or_text, name) -> path of a scenario file in tmp_path."""
    def _write(content, name: str = "s.json") -> Path:
        path = tmp_path / name
        path.write_text(content if isinstance(content, str) else json.dumps(content))
        return path
    return _write


def strategy_from(name: str, fn):
    """A strategy object named ``name`` whose candidate table is ``fn(scenario, graph,
    goal, settings) -> (table or None, detail)``: a stand-in for the planner's own
    strategies, passed to ``plan(..., strategies=[...])``."""
    from planner.pipeline.strategy import Strategy

    class FromFunction(Strategy):
        def plan_table(self, problem):
            return fn(problem.scenario, problem.graph, problem.goal, problem.settings)

    strategy = FromFunction()
    strategy.name = name
    return strategy
