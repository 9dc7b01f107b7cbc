"""``rollout(scenario)``: the paper's cooperative artificial potential field rollout
towards the checked targets (the ``planner rollout`` job)."""
from __future__ import annotations

import numpy as np

from ..feasibility.check import check
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Scenario
from ..potential.apf import FieldSettings
from ..potential.rollout import (
    RolloutProblem,
    RolloutResult,
    RolloutSettings,
    build_rollout,
    run_rollout,
)


def rollout_problem(scenario: Scenario, field_settings: FieldSettings,
                    settings: RolloutSettings, graph: NeighbourGraph | None = None
                    ) -> RolloutProblem:
    """The rollout towards the checked end poses: each positioner with a reachable
    target is attracted to it; the others hold their start pose."""
    graph = graph or neighbour_graph(scenario.positioners, scenario.fiducials)
    checked = check(scenario, graph)
    targeted = np.zeros(scenario.n, dtype=bool)
    targeted[scenario.targets.index] = True
    targeted &= checked.reachable
    return build_rollout(scenario, field_settings, settings, checked.end_pose, targeted, graph)


def rollout(scenario: Scenario, field_settings: FieldSettings | None = None,
            settings: RolloutSettings | None = None) -> RolloutResult:
    """Build and run a rollout of ``scenario`` towards its checked targets (defaults:
    CAPF, capsule repulsion, the scenario's parameters)."""
    field_settings = field_settings or FieldSettings.from_parameters(scenario.parameters)
    settings = settings or RolloutSettings()
    return run_rollout(rollout_problem(scenario, field_settings, settings), settings)
