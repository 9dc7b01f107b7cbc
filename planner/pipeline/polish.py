"""Polishing the winning plan, each step verified again and kept only where it ends
sooner: the per-positioner retiming (:mod:`planner.retime.warp`; paths kept, waits on
neighbours that cannot touch removed), optionally of paths shortened first
(:mod:`planner.retime.shorten`), then the catch-up of the positioners that end the plan
last (:mod:`planner.optimise.catchup`), then the minimum-time NLP of the group that
still ends it last (:mod:`planner.optimise.mintime`, CasADi and IPOPT)."""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..io.export import CommandTable, grid_from_table
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Scenario
from ..optimise.catchup import catch_up
from ..optimise.mintime import min_time
from ..retime.shorten import shorten, variants_for
from ..retime.warp import WarpResult, warp
from ..verification import VerifyResult, verify
from ..workers import Workers, run_all
from .result import Attempt
from .settings import PlanSettings
from .strategies.windows import Grid, schedule_dt
from .strategy import PlanProblem


@dataclass(frozen=True)
class Candidate:
    """A verified table, its verification, and the strategy that made it."""

    table: CommandTable
    verification: VerifyResult
    strategy: str


def warp_grid(st: PlanSettings, table: CommandTable, bound_s: float, ids: np.ndarray
              ) -> Grid | None:
    """The grid of the verified ``table`` where it is to be retimed: over
    ``st.warp.min_ratio`` times the bound, rows in the order of ``ids``; else None."""
    if not st.warp.active or table.makespan_s <= st.warp.min_ratio * bound_s:
        return None
    grid = grid_from_table(table)
    return grid if grid is not None and np.array_equal(table.ids, ids) else None


def warped(problem: PlanProblem, best: Candidate, grid: Grid) -> tuple[Candidate, Attempt]:
    """``best``, or the shortest retiming of its grid that verifies and ends sooner; and
    the attempt's record. The grid's own paths are retimed and, where ``st.shorten``
    is active and the plan is over its ``min_ratio`` times the bound, each variant of
    shortened paths too (which ends soonest varies from field to field), side by side
    in ``st.schedule.workers`` processes, each stopped once it is no shorter than
    ``best``."""
    ts = time.perf_counter()
    st = problem.settings
    far = best.table.makespan_s > st.shorten.min_ratio * problem.bound_s
    variants = [()] + list(variants_for(st.shorten, *grid[1].shape[:2]) if far else ())
    limit = best.table.makespan_s
    with Workers(st.schedule.workers) as pool:
        # The variants with more layouts take longest: they go first.
        calls = [(problem.scenario, problem.graph, st, grid, layouts, limit, st.schedule.workers)
                 for layouts in variants[::-1]]
        outcomes = run_all(pool, warp_variant, calls)[::-1]
    runs = [(name, r, r.converged and r.makespan_s < limit) for name, r in outcomes]
    details = [f"{name}: {limit:.2f} -> {r.makespan_s:.2f} s in {r.rounds} rounds"
               + ("" if ok else " (not kept)") for name, r, ok in runs]
    detail = f"tick {st.warp.tick_s * 1000:g} ms; " + "; ".join(details)
    for name, result, _ in sorted((run for run in runs if run[2]),
                                  key=lambda run: run[1].makespan_s):
        checked = verify(problem.scenario, result.table, st.verify)
        if checked.ok:
            return (Candidate(result.table, checked, best.strategy),
                    Attempt("warp", True, result.makespan_s, detail + f"; kept: {name}",
                            time.perf_counter() - ts))
        detail += f"; {name}: verification failed ({len(checked.violations)} violations)"
    return best, Attempt("warp", False, float("nan"), detail, time.perf_counter() - ts)


def warp_variant(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, grid: Grid,
                 layouts: tuple[str, ...], limit_s: float, threads: int
                 ) -> tuple[str, WarpResult]:
    """One variant of :func:`warped` (runs in a worker process too): the grid with its
    paths shortened in ``layouts`` (its own paths where there are none), retimed and
    stopped at ``limit_s``; its name and the retiming."""
    pos = scenario.positioners
    name, q = "own paths", grid[1]
    if layouts:
        short = shorten(pos, graph, scenario.fiducials, *grid, st.shorten, layouts)
        name, q = (f"shortened ({'/'.join(layouts)}: {short.shortcuts} shortcuts, "
                   f"longest path {short.travel_before_s.max():.2f} -> "
                   f"{short.travel_s.max():.2f} s)", short.q)
    return name, warp(pos, graph, q, st.warp, limit_s=limit_s, threads=threads)


def catching_up(st: PlanSettings, table: CommandTable, bound_s: float, ids: np.ndarray
                ) -> bool:
    """Whether the verified ``table`` gets its latecomers caught up: over
    ``st.catch_up.min_ratio`` times the bound, rows in the order of ``ids``."""
    return (st.catch_up.active and table.makespan_s > st.catch_up.min_ratio * bound_s
            and np.array_equal(table.ids, ids))


def caught_up(problem: PlanProblem, best: Candidate) -> tuple[Candidate, Attempt]:
    """``best`` with its latecomers caught up (each tier's whole table verified and kept
    only if it verifies), where that ends sooner; and the attempt's record. Its knots
    are no further apart than the schedule's."""
    ts = time.perf_counter()
    st, pos = problem.settings, problem.scenario.positioners
    settings = replace(st.catch_up, dt_s=schedule_dt(pos, st.catch_up.dt_s, st.portfolio),
                       fine_dt_s=schedule_dt(pos, st.catch_up.fine_dt_s, st.portfolio))
    with Workers(st.schedule.workers) as pool:
        result = catch_up(problem.scenario, problem.graph, best.table, settings, st.verify,
                          pool, problem.bound_s)
    detail = f"{result.qps} QPs; {result.detail}"
    if result.verification is not None and result.table.makespan_s < best.table.makespan_s:
        return (Candidate(result.table, result.verification, best.strategy),
                Attempt("catch-up", True, result.table.makespan_s, detail,
                        time.perf_counter() - ts))
    return best, Attempt("catch-up", False, float("nan"), detail, time.perf_counter() - ts)


def timing_min(st: PlanSettings, table: CommandTable, bound_s: float, ids: np.ndarray) -> bool:
    """Whether the verified ``table`` gets its last group solved for minimum time:
    over ``st.min_time.min_ratio`` times the bound, rows in the order of ``ids``."""
    return (st.min_time.active and table.makespan_s > st.min_time.min_ratio * bound_s
            and np.array_equal(table.ids, ids))


def min_timed(problem: PlanProblem, best: Candidate) -> tuple[Candidate, Attempt]:
    """``best`` with the group that ends it last solved for minimum time, where that
    verifies and ends sooner; and the attempt's record."""
    st = problem.settings
    result = min_time(problem.scenario, problem.graph, best.table, st.min_time, st.catch_up,
                      st.verify)
    ids = problem.scenario.positioners.ids[result.rows].tolist()
    detail = f"IPOPT on {ids}, {result.solves} solves: " + "; ".join(result.tries)
    if result.verification is not None and result.table.makespan_s < best.table.makespan_s:
        return (Candidate(result.table, result.verification, best.strategy),
                Attempt("min-time", True, result.table.makespan_s, detail, result.wall_time_s))
    return best, Attempt("min-time", False, float("nan"), detail, result.wall_time_s)
