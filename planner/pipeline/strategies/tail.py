"""Tails: where a grid leaves positioners short of their goals, a short refined motion
that brings them home with the rest of the field held where the grid ends."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...io.export import table_from_grid
from ...model.neighbours import NeighbourGraph, neighbour_graph
from ...model.scenario import Positioners, Scenario
from ...optimise.refine import knot_times
from ...verification import VerifySettings, verify
from ...workers import Workers, run_all
from ..goals import unreached_rows
from ..settings import PlanSettings
from .refined import refine_grid, straight_start, warm_start
from .windows import Grid


def joined(pos: Positioners, first: Grid, second: Grid, margin: float) -> Grid:
    """Grid ``first`` followed by grid ``second``, which starts where ``first`` ends.
    Each keeps the limits at its own knots, but the knot they share is neither's: the
    intervals next to it get longer where the acceleration there breaks a limit
    (times x ``margin``; the path is the same)."""
    (t_a, q_a), (t_b, q_b) = first, second
    times = np.concatenate([t_a, t_a[-1] + t_b[1:] - t_b[0]])
    q = np.concatenate([q_a, q_b[1:]])
    return knot_times(pos, q, margin, h0=np.diff(times)), q


def tail(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, grid: Grid,
         goal: np.ndarray, aim: str = "their goals") -> tuple[np.ndarray, np.ndarray, str]:
    """Grid followed, where it leaves positioners short of ``goal`` (N, 2) deg, by a
    tail that brings them home: three warm starts from where the grid ends, for those
    positioners and ``st.portfolio.tail_hops`` of neighbours (a CAPF rollout, half of
    it and half the straight lines, the straight lines), each refined with the rest of
    the field fixed there. The shortest clear one is joined on; where none is clear,
    the same with one hop more (none clear: the grid as it is). Also the detail (""
    if nothing was short; ``aim`` names what ``goal`` is in it)."""
    times, q = grid
    short = unreached_rows(q[-1], goal)
    if not len(short):
        return times, q, ""
    detail = f"tail for {len(short)} positioners short of {aim}"
    hops = st.portfolio.tail_hops
    for more_hops in (hops, hops + 1):
        best, more, grazed = tail_from(scenario, graph, st, q[-1], goal, short, more_hops)
        detail += more
        if best is None and grazed:    # clear at its knots only: again, knots twice as dense
            denser = replace(st, portfolio=replace(
                st.portfolio, warm_step_deg=0.5 * st.portfolio.warm_step_deg))
            best, more, _ = tail_from(scenario, graph, denser, q[-1], goal, short, more_hops)
            detail += f"; knots twice as dense{more}"
        if best is not None:
            times, q = joined(scenario.positioners, (times, q), best, st.timing.limit_margin)
            return times, q, detail
    return times, q, detail + "; not kept"


def tail_from(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, end: np.ndarray,
              goal: np.ndarray, short: np.ndarray, hops: int
              ) -> tuple[Grid | None, str, bool]:
    """The shortest clear tail (or None) from ``end`` (N, 2) deg of rows ``short`` and
    ``hops`` of neighbours, of the three warm starts of :func:`tail`, refined side by
    side in ``st.schedule.workers`` processes; its detail; and whether a refined tail
    was clear at its knots but not between them. The refinement sees clearances at
    knots and midpoints only; a tail is kept only where the verifier finds it clear
    all along its motion, so that a shorter tail that grazes a neighbour between
    knots does not displace a longer one that is clear."""
    pos = scenario.positioners
    rows = short
    for _ in range(hops):
        rows = graph.with_neighbours(rows)
    local = replace(scenario.subset(rows), start=end[rows])
    rolled = warm_start(local, neighbour_graph(local.positioners, local.fiducials), goal[rows],
                        st.portfolio)
    straight = straight_start(local, goal[rows], len(rolled))
    starts = (("CAPF", rolled), ("blend", 0.5 * (rolled + straight)), ("straight", straight))
    detail = f"; {len(rows)} around them ({hops} hops)"
    calls = []
    for _, warm in starts:
        q0 = np.repeat(end[None], len(warm), axis=0)
        q0[:, rows] = warm
        calls.append((pos, graph, scenario.fiducials, q0, st))
    with Workers(st.schedule.workers) as pool:     # independent: side by side
        outcomes = run_all(pool, refine_grid, calls)
    best, grazed = None, False
    for (label, _), (refined, more) in zip(starts, outcomes, strict=True):
        detail += f"; from the {label} warm start: {more}"
        if refined is not None:
            detail += f" ({refined[0][-1]:.2f} s)"
            if not clear_all_along(scenario, end, refined, st.verify):
                detail += ", not clear between its knots"
                grazed = True
            elif best is None or refined[0][-1] < best[0][-1]:
                best = refined
    return best, detail, grazed


def clear_all_along(scenario: Scenario, end: np.ndarray, grid: Grid,
                    settings: VerifySettings) -> bool:
    """Whether the verifier (with the plan's ``settings``) finds no collision, with a
    neighbour or a fiducial, in the motion of ``grid`` from ``end`` (N, 2) deg, the
    whole field as the grid moves it."""
    times, q = grid
    checked = verify(replace(scenario, start=end),
                     table_from_grid(scenario.positioners.ids, times, q), settings)
    return not any(v.kind in ("collision", "fiducial_collision") for v in checked.violations)
