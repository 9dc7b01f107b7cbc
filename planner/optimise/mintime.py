"""Minimum time for the group that ends a plan last: its joint trajectories solved
again by IPOPT (:mod:`planner.optimise.nlp`), paths and timing together.

The group: the positioners that finish within :attr:`MinTimeSettings.tail` of the
makespan, with the neighbours they come within :attr:`MinTimeSettings.near_mm` of
(at most :attr:`MinTimeSettings.max_rows`); every other positioner keeps its verified
motion, a moving obstacle. The group's end time comes down from where it ends now
towards the slowest of its single moves (Ruckig, at the motors' limits), at the
fractions :attr:`MinTimeSettings.steps` of the way, each warm-started from the last
verified solution squeezed uniformly to the new time (IPOPT restores the limits the
squeeze breaks), as long as the whole table verifies and ends sooner: a continuation
in the end time, which IPOPT follows more surely than a cold start near the bound.
Where a positioner outside the group ends the plan last (after a success, or a
solution that verifies but ends the plan no sooner), the group is chosen again and
the continuation goes on with it (the tries are shared).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..io.export import CommandTable
from ..model.motion import min_durations
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Scenario
from ..verification import VerifyResult, VerifySettings, verify
from .catchup import replaced
from .catchup_qp import CatchUpProblem, CatchUpSettings, finish_times
from .clearance import clearances
from .nlp import NlpSettings, solve_catch_up_nlp


@dataclass(frozen=True)
class MinTimeSettings:
    """active; min_ratio: plans over this times the bound get it; tail: the group is
    what finishes in the last ``tail`` of the makespan (a fraction); near_mm: and the
    neighbours those come this close to; max_rows: at most this many in the group;
    steps: end times tried, as fractions of the way from the group's slowest single
    move to where it ends now (from the largest down), and after one fails, the
    midpoint between it and where the group ends by then; dt_s: the grid's spacing (s, at
    most); tries: end times tried, at most (IPOPT solves are capped by their
    iterations, ``nlp.max_iter``, not by the clock: the plan must not depend on the
    machine's speed); nlp: IPOPT's."""

    active: bool = True
    min_ratio: float = 1.1
    tail: float = 0.03
    near_mm: float = 3.0
    max_rows: int = 8
    steps: tuple[float, ...] = (0.8, 0.5, 0.2)
    dt_s: float = 0.2
    tries: int = 3
    nlp: NlpSettings = NlpSettings()


@dataclass(frozen=True)
class MinTimeResult:
    """table: the verified table (the given one where nothing shorter verified);
    verification (None where unchanged); rows: every group solved; tries: a line per
    end time tried; solves: IPOPT solves; wall_time_s."""

    table: CommandTable
    verification: VerifyResult | None
    rows: np.ndarray
    tries: tuple[str, ...]
    solves: int
    wall_time_s: float


def min_time(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
             settings: MinTimeSettings, catch: CatchUpSettings,
             verify_settings: VerifySettings | None = None) -> MinTimeResult:
    """``table`` (verified, rows in positioner order) with its last group solved for
    minimum time, where that verifies (see the module docstring)."""
    t0 = time.perf_counter()
    pos = scenario.positioners
    rows, ends = _next_group(scenario, graph, table, settings)
    groups = [rows]
    tries: list[str] = []
    solves, attempts, best, checked_best = 0, 0, table, None
    while ends and attempts < settings.tries:
        end_s = ends.pop(0)
        current = min(float(finish_times(best, pos.amax)[rows].max()), best.makespan_s)
        if end_s >= current - 1e-3:
            continue
        cand, checked, line, used = _attempt(scenario, graph, best, rows, end_s, settings,
                                             catch, verify_settings)
        solves, attempts = solves + used, attempts + 1
        tries.append(line)
        if cand is not None:
            best, checked_best = cand, checked
        regroup, more = (_next_group(scenario, graph, best, settings)
                         if _others_end_it(best, rows, pos.amax) else (rows, []))
        if not np.array_equal(regroup, rows):
            rows, ends = regroup, more     # go on with those that end the plan now
            groups.append(rows)
            tries.append(f"then IPOPT on {rows.tolist()}")
        elif cand is None:     # halfway back towards where the group ends now
            ends = [0.5 * (end_s + current)]
    return MinTimeResult(best, checked_best, np.unique(np.concatenate(groups)), tuple(tries),
                         solves, time.perf_counter() - t0)


def _others_end_it(table: CommandTable, rows: np.ndarray, amax: np.ndarray) -> bool:
    """Whether a positioner outside ``rows`` is among those that end ``table`` last."""
    finish = finish_times(table, amax)
    outside = np.ones(len(finish), dtype=bool)
    outside[rows] = False
    return float(finish[outside].max(initial=0.0)) >= float(finish.max()) - 1e-3


def _next_group(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
                settings: MinTimeSettings) -> tuple[np.ndarray, list[float]]:
    """The group that ends ``table`` last (:func:`_group`) and the end times (s) to try
    for it, from the latest down: the fractions ``steps`` of the way from its slowest
    single move to where it ends now."""
    pos = scenario.positioners
    finish = finish_times(table, pos.amax)
    rows = _group(scenario, graph, table, finish, settings)
    last = table.q_deg[table.offsets[1:] - 1]
    single = float(min_durations(pos.subset(rows), scenario.start[rows], last[rows]).max())
    now = min(float(finish[rows].max()), table.makespan_s)
    return rows, [single + f * (now - single) for f in sorted(settings.steps, reverse=True)]


def _attempt(scenario: Scenario, graph: NeighbourGraph, table: CommandTable, rows: np.ndarray,
             end_s: float, settings: MinTimeSettings, catch: CatchUpSettings,
             verify_settings: VerifySettings | None
             ) -> tuple[CommandTable | None, VerifyResult | None, str, int]:
    """The group ``rows`` of ``table`` solved to end by ``end_s``: the whole table
    where it verifies and ends sooner (else None), its verification (None where
    IPOPT found nothing to verify), a line, the IPOPT solves."""
    pos = scenario.positioners
    problem = _problem(scenario, graph, table, rows, end_s, settings)
    out = solve_catch_up_nlp(pos, graph, problem, catch, settings.nlp)
    if not out.ok:
        why = "IPOPT found no solution" if out.qp_failed else \
            f"short of clearance ({out.worst_mm:.3f} mm)"
        return None, None, f"by {end_s:.2f} s: {why}", out.qps
    cand = replaced(table, rows, problem.times, out.q[:, rows], pos.amax)
    checked = verify(scenario, cand, verify_settings)
    if not checked.ok or cand.makespan_s >= table.makespan_s - 1e-3:
        why = "not shorter" if checked.ok else f"{len(checked.violations)} violations"
        return None, checked, f"by {end_s:.2f} s: {why}", out.qps
    return (cand, checked, f"by {end_s:.2f} s: verified, {table.makespan_s:.2f} -> "
            f"{cand.makespan_s:.2f} s", out.qps)


def _group(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
           finish: np.ndarray, st: MinTimeSettings) -> np.ndarray:
    """The latest finishers and the neighbours they come near (see the module
    docstring), the latest first where there are more than ``max_rows``."""
    pos = scenario.positioners
    order = np.argsort(-finish, kind="stable")
    late = order[finish[order] > (1.0 - st.tail) * finish[order[0]]][:st.max_rows]
    pairs = graph.pairs[np.isin(graph.pairs, late).any(axis=1)]
    if len(pairs):
        times = np.arange(0.0, table.makespan_s + st.dt_s, st.dt_s)
        q = np.zeros((len(times), pos.n, 2))
        near = np.unique(pairs)
        q[:, near] = table.sample(times, near)
        close = pairs[(clearances(pos, q, pairs) < st.near_mm).any(axis=0)]
        extra = [r for r in np.unique(close) if r not in late]
        extra.sort(key=lambda r: -finish[r])
        late = np.concatenate([late, np.array(extra, dtype=np.int64)])[:st.max_rows]
    return np.sort(late)


def _problem(scenario: Scenario, graph: NeighbourGraph, table: CommandTable, rows: np.ndarray,
             end_s: float, st: MinTimeSettings) -> CatchUpProblem:
    """The group ``rows`` to end by ``end_s`` on a uniform grid, warm-started from its
    own motion squeezed onto the grid, the whole group by one factor (limits aside);
    the others fixed."""
    pos = scenario.positioners
    k_count = max(4, int(np.ceil(end_s / st.dt_s)) + 1)
    times = np.linspace(0.0, end_s, k_count)
    near = graph.with_neighbours(rows)
    q = np.zeros((k_count, pos.n, 2))
    q[:, near] = table.sample(times, near)
    finish = finish_times(table, pos.amax)
    # One scale for the whole group: its members keep their timing relative to each
    # other (and so their clearances); only the limits are broken, by the squeeze.
    scale = max(float(finish[rows].max()), end_s) / end_s
    for r in rows:
        t, qr = table.knots(int(r))
        q[:, r] = np.stack([np.interp(times * scale, t, qr[:, j]) for j in range(2)], axis=1)
        q[-1, r] = qr[-1]
    until = np.full(len(rows), k_count - 2, dtype=np.int64)
    pairs = graph.pairs[np.isin(graph.pairs, rows).any(axis=1)]
    # What each pair had in the table: it is asked no more where that is less.
    seen = np.arange(0.0, table.makespan_s + st.dt_s, st.dt_s)
    before = np.zeros((len(seen), pos.n, 2))
    before[:, near] = table.sample(seen, near)
    had = clearances(pos, before, pairs).min(axis=0, initial=np.inf)
    return CatchUpProblem(rows, rows, times, q, until, pairs, had)
