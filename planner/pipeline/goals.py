"""The goals of a plan: the checked end poses with every problem resolved (a positioner
that cannot reach its target stays at its start, with a reason), and which rows a
candidate table leaves short of them."""
from __future__ import annotations

import numpy as np

from ..feasibility.check import CheckResult
from ..io.export import CommandTable
from ..model.geometry import forward_kinematics, pair_clearance
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners, Scenario
from .result import Unreached, UnreachedReason


def resolve_goals(scenario: Scenario, checked: CheckResult,
                  graph: NeighbourGraph) -> tuple[np.ndarray, list[Unreached]]:
    """Goal poses (N, 2) deg: the checked end poses, with every problem resolved by
    leaving positioners at their start pose, each with a reason. An end-pose
    collision is resolved against the lower-priority target (ties: larger id)."""
    pos, ids = scenario.positioners, scenario.positioners.ids
    goal = checked.end_pose.copy()
    unreached: dict[int, Unreached] = {}
    row = {int(pid): i for i, pid in enumerate(ids)}
    for p in checked.problems:
        if p.kind in ("unreachable", "disabled"):
            unreached[p.positioner] = Unreached(p.positioner, UnreachedReason(p.kind), p.detail)
            goal[row[p.positioner]] = scenario.start[row[p.positioner]]
        elif p.kind == "fiducial_collision" and p.phase == "end":
            goal[row[p.positioner]] = scenario.start[row[p.positioner]]
            unreached[p.positioner] = Unreached(p.positioner, UnreachedReason.END_COLLISION,
                                                p.detail)
    # Whoever stays at its start is an obstacle there: the pair loop below sees it.
    priority = np.full(scenario.n, -1.0)
    priority[scenario.targets.index] = scenario.targets.priority
    for _ in range(scenario.n):
        elbow, tip = forward_kinematics(pos, goal)
        clear = pair_clearance(pos, elbow, tip, graph.pairs)
        bad = graph.pairs[clear < 0]
        if not len(bad):
            break
        i, j = int(bad[0, 0]), int(bad[0, 1])
        loser = j if (priority[i], -ids[i]) > (priority[j], -ids[j]) else i
        other = i if loser == j else j
        if np.allclose(goal[loser], scenario.start[loser]):
            loser, other = other, loser  # it is already home: the other one yields
        why = (" at its start, where it stays" if np.allclose(goal[other], scenario.start[other])
               else "'s (higher priority)")
        goal[loser] = scenario.start[loser]
        unreached[int(ids[loser])] = Unreached(int(ids[loser]), UnreachedReason.END_COLLISION,
                                               f"end pose collides with positioner "
                                               f"{int(ids[other])}{why}")
    has_target = set(int(ids[k]) for k in scenario.targets.index)
    return goal, sorted((u for u in unreached.values() if u.positioner in has_target),
                        key=lambda u: u.positioner)


def short_of_goal(scenario: Scenario, table: CommandTable, goal: np.ndarray) -> np.ndarray:
    """Rows of the positioners whose last knot in ``table`` is not their goal."""
    last = table.q_deg[table.offsets[1:] - 1]
    order = np.argsort(table.ids)
    ids_sorted = table.ids[order]
    rows = order[np.searchsorted(ids_sorted, scenario.positioners.ids)]
    return unreached_rows(last[rows], goal)


def left_short(scenario: Scenario, strategy: str, short: np.ndarray,
               unreached: list[Unreached]) -> list[Unreached]:
    """``unreached`` and the positioners with targets that the verified plan of
    ``strategy`` leaves short of their goals (``no_path``)."""
    has_target = np.zeros(scenario.n, dtype=bool)
    has_target[scenario.targets.index] = True
    known = {u.positioner for u in unreached}
    ids = scenario.positioners.ids
    more = [Unreached(int(ids[i]), UnreachedReason.NO_PATH,
                      f"no strategy found a verified plan that reaches it; the {strategy} "
                      f"plan leaves it short of its target")
            for i in short if has_target[i] and int(ids[i]) not in known]
    return sorted(unreached + more, key=lambda u: u.positioner)


def unreached_rows(end: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Rows whose pose ``end`` (N, 2) deg is not ``goal`` (N, 2) deg."""
    return np.flatnonzero(~np.isclose(end, goal, atol=1e-6).all(axis=1))


def clear_ends(pos: Positioners, graph: NeighbourGraph, goal: np.ndarray, rest: np.ndarray,
               fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``goal`` (N, 2) deg where the end poses collide (rows ``fixed`` rest on theirs):
    the other rows of each colliding pair end on ``rest`` (N, 2) deg instead, in turn
    until none collide (or only fixed rows do); and those rows. A schedule's goals must
    be clear of each other: it allows what its ends allow."""
    goal = goal.copy()
    held = np.zeros(pos.n, dtype=bool)
    held[fixed] = True
    for _ in range(pos.n):
        elbow, tip = forward_kinematics(pos, goal)
        rows = np.unique(graph.pairs[pair_clearance(pos, elbow, tip, graph.pairs) < 0])
        rows = rows[~held[rows]]
        if not len(rows):
            break
        held[rows] = True
        goal[rows] = rest[rows]
    held[fixed] = False
    return goal, np.flatnonzero(held)
