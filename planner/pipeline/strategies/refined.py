"""The whole-field SCP strategies: a warm start (a CAPF rollout, the straight lines, or
half of each) refined by sequential convex programming (:func:`planner.optimise.refine.refine`)
and timed to the limits. They take seconds to minutes per try above ~100 positioners,
so they apply only up to ``PlanSettings.whole_field_max``."""
from __future__ import annotations

import numpy as np

from ...io.export import CommandTable, table_from_grid
from ...model.neighbours import NeighbourGraph
from ...model.scenario import Fiducials, Positioners, Scenario
from ...optimise.clearance import fiducial_rows
from ...optimise.refine import knot_times, refine
from ...potential.apf import FieldSettings
from ...potential.rollout import RolloutSettings, build_rollout, run_rollout
from ..settings import PlanSettings, PortfolioSettings
from ..strategy import PlanProblem, Strategy


def warm_start(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
               st: PortfolioSettings) -> np.ndarray:
    """(K, N, 2) deg: a CAPF rollout towards ``goal`` resampled to K knots (K so that no
    joint moves more than ``st.warm_step_deg`` between knots, within the knot counts
    allowed), with every positioner that did not converge drifting smoothly onto its
    goal over the whole grid."""
    fs = FieldSettings.from_parameters(scenario.parameters)
    rs = RolloutSettings(t_max_s=st.rollout_t_max_s, give_up_s=st.rollout_give_up_s)
    problem = build_rollout(scenario, fs, rs, goal, graph=graph)
    traj = run_rollout(problem, rs).q                                   # (T, N, 2)
    steps = np.abs(np.diff(traj, axis=0)).max(axis=(1, 2)).sum()
    k_count = knot_count(steps, st.warm_step_deg, st)
    idx = np.linspace(0, len(traj) - 1, k_count)
    lo = np.floor(idx).astype(int)
    hi = np.minimum(lo + 1, len(traj) - 1)
    w = (idx - lo)[:, None, None]
    q = (1 - w) * traj[lo] + w * traj[hi]
    s = np.linspace(0.0, 1.0, k_count)
    smooth = (3 * s**2 - 2 * s**3)[:, None, None]
    q = q + smooth * (goal - q[-1])[None]
    rng = scenario.positioners.joint_range
    q = np.clip(q, rng[None, :, :, 0], rng[None, :, :, 1])
    q[0], q[-1] = scenario.start, goal
    return q


def knot_count(travel_deg: float, step_deg: float, st: PortfolioSettings) -> int:
    """Knots for a motion of ``travel_deg`` with at most ``step_deg`` between knots."""
    return int(np.clip(np.ceil(travel_deg / step_deg) + 2, st.min_knots, st.max_knots))


def straight_start(scenario: Scenario, goal: np.ndarray, k_count: int) -> np.ndarray:
    """(K, N, 2) deg: every positioner on its straight joint-space line, K knots."""
    s = np.linspace(0.0, 1.0, k_count)[:, None, None]
    q = scenario.start[None] + s * (goal - scenario.start)[None]
    q[-1] = goal
    return q


def refine_grid(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, q0: np.ndarray,
                st: PlanSettings) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """Warm start q0 (K, N, 2) deg refined and timed to the limits: knot times (K,) s
    and knots, or None where collisions are left (with each other, or with a
    fiducial: the refinement sees only the pairs); and the detail. (Runs in a worker
    process too.)"""
    result = refine(pos, graph, q0)
    if result.min_clearance_mm < 0:  # (margins not quite met are for verify() to judge)
        return None, (f"refinement left collisions (min clearance {result.min_clearance_mm:.3f} "
                      f"mm after {result.iterations} QPs on groups of {list(result.groups)[:10]})")
    on_fiducial = fiducial_rows(pos, fiducials, graph.fiducial_pairs, result.q)
    if len(on_fiducial):
        return None, (f"refinement moved {len(on_fiducial)} positioners through a fiducial "
                      f"({pos.ids[on_fiducial][:10].tolist()})")
    times = knot_times(pos, result.q, st.timing.limit_margin)
    return (times, result.q), (f"{result.iterations} QPs on {len(result.groups)} groups, "
                               f"{len(result.q)} knots")


class _WholeField(Strategy):
    whole_field = True
    label = ""

    def warm(self, problem: PlanProblem) -> np.ndarray:
        raise NotImplementedError

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        pos = problem.scenario.positioners
        grid, detail = refine_grid(pos, problem.graph, problem.scenario.fiducials,
                                   self.warm(problem), problem.settings)
        if grid is None:
            return None, detail
        return table_from_grid(pos.ids, *grid), f"{self.label}, {detail}"


def rolled(problem: PlanProblem) -> np.ndarray:
    """The problem's CAPF warm start, computed once and kept in its memo."""
    if problem.memo.rollout is None:
        problem.memo.rollout = warm_start(problem.scenario, problem.graph, problem.goal,
                                          problem.settings.portfolio)
    return problem.memo.rollout


class Refined(_WholeField):
    """SCP from the CAPF rollout."""

    name, label = "refined", "CAPF warm start"

    def warm(self, problem: PlanProblem) -> np.ndarray:
        return rolled(problem)


class RefinedBlend(_WholeField):
    """SCP from half the CAPF rollout and half the straight lines."""

    name, label = "refined-blend", "half CAPF, half straight warm start"

    def warm(self, problem: PlanProblem) -> np.ndarray:
        q = rolled(problem)
        return 0.5 * (q + straight_start(problem.scenario, problem.goal, len(q)))


class RefinedStraight(_WholeField):
    """SCP from the straight lines on a fine grid (room for the SCP to bend them)."""

    name, label = "refined-straight", "straight-line warm start"

    def warm(self, problem: PlanProblem) -> np.ndarray:
        scenario, st = problem.scenario, problem.settings.portfolio
        travel = float(np.abs(problem.goal - scenario.start).max(initial=0.0))
        return straight_start(scenario, problem.goal,
                              knot_count(travel, st.straight_step_deg, st))
