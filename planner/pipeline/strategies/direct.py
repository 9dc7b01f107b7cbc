"""``direct``: every positioner on its straight joint-space line under one common Ruckig
time scaling; it plans within the limit margin of the lower bound wherever the straight
moves do not interfere."""
from __future__ import annotations

import numpy as np

from ...io.export import CommandTable, table_from_grid
from ...model.motion import synchronous_segment
from ...model.scenario import Positioners
from ...optimise.clearance import clearances
from ..strategy import PlanProblem, Strategy


class Direct(Strategy):
    """Straight joint-space moves, rejected without verification where arms overlap at
    a knot or halfway between (the motors interpolate linearly between knots)."""

    name = "direct"

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        scenario, st = problem.scenario, problem.settings
        pos = scenario.positioners
        times, q = synchronous_segment(pos, scenario.start, problem.goal, st.timing)
        found = straight_overlap(pos, q, problem.graph.pairs, st.portfolio.overlap_chunk)
        if found is not None:
            return None, (f"straight joint-space moves: {found[1]} pairs overlap near "
                          f"t = {times[found[0]]:.2f} s")
        return table_from_grid(pos.ids, times, q), "straight joint-space moves"


def straight_overlap(pos: Positioners, q: np.ndarray, pairs: np.ndarray, chunk: int = 8
                     ) -> tuple[int, int] | None:
    """Where arms of ``pairs`` overlap at a knot of q (K, N, 2) deg or halfway
    between: (a knot near there, the pairs overlapping in its chunk of ``chunk``
    knots), or None. Chunks are searched from the middle of the motion out, where
    straight moves meet, so that a large field with an overlap is told quickly."""
    if not len(pairs):
        return None
    starts = chunk_starts(q, chunk)
    for k0 in starts[np.argsort(np.abs(starts + chunk / 2 - len(q) / 2), kind="stable")]:
        crossed = chunk_crossed(pos, q, pairs, int(k0), chunk)
        if crossed.any():
            return int(k0), int(crossed.sum())
    return None


def straight_crossings(problem: PlanProblem) -> float:
    """Neighbour pairs per positioner whose arms cross somewhere along the straight
    joint-space moves from the start to the goal (``direct``'s motion, at its knots
    and midpoints)."""
    scenario, graph, st = problem.scenario, problem.graph, problem.settings
    if not scenario.n or not len(graph.pairs):
        return 0.0
    _, q = synchronous_segment(scenario.positioners, scenario.start, problem.goal, st.timing)
    chunk = st.portfolio.overlap_chunk
    crossed = np.zeros(len(graph.pairs), dtype=bool)
    for k0 in chunk_starts(q, chunk):
        crossed |= chunk_crossed(scenario.positioners, q, graph.pairs, int(k0), chunk)
    return float(crossed.sum()) / scenario.n


def chunk_starts(q: np.ndarray, chunk: int) -> np.ndarray:
    """First knots of the chunks of ``chunk`` intervals of q (K, N, 2) deg."""
    return np.arange(0, max(len(q) - 1, 1), chunk)


def chunk_crossed(pos: Positioners, q: np.ndarray, pairs: np.ndarray, k0: int, chunk: int
                  ) -> np.ndarray:
    """(P,) bool: ``pairs`` whose arms overlap in grid q (K, N, 2) deg at a knot of the
    chunk of ``chunk`` intervals from knot k0, or halfway between two."""
    return np.asarray((clearances(pos, q[k0:k0 + chunk + 1], pairs) < 0).any(axis=0))
