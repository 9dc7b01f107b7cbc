"""Catching up the latecomers: the positioners that end a verified plan last,
planned again in time with everybody else fixed.

A retimed plan (:mod:`planner.retime.warp`) often ends with a tail of a few
positioners that waited on each other for long, well after everybody else. Their
paths are fine; their timing is not. :func:`catch_up` takes a *tier* of them, those that end in the
last ``gaps[0]`` of the makespan (at most ``max_rows``: then the latest and
when the next ends), and gives them new trajectories on a uniform grid of
knots (``dt_s`` apart at most) from t = 0 to that time, every other positioner
fixed as a moving obstacle at its table's motion. Group by group (latecomers
that are neighbours together):

1. warm start: each latecomer's own path, each interval of it kept as long
   as it needs at full speed and the rest (waits above all) shortened in the
   same proportion, to end in time (:func:`squeezed`); the fixed rows its warm
   start comes too close to are freed as well (their own motion as warm start;
   they must end where they ended before, and by then);
2. SCP with OSQP over the grid's knots (the linearised clearances of
   :mod:`planner.refine`, with slacks; a proximal objective), with the start
   and the goal fixed, and the steps and second differences *hard* within the
   motors' velocity and acceleration limits at the grid's spacing (x
   ``limit_margin``), so that the knots, written as they are, keep the
   limits; the first step as if the positioner rested before it, the last
   interval a rest. Each pair keeps ``margin_mm`` at the knots and midpoints,
   or the least clearance it had in the table if that is less;
3. where that stays short of clearance, again with the fixed rows it stays
   short to freed too, up to ``widen`` times and ``max_free`` rows;
   where it still does (or a latecomer's moves alone take longer), with
   ``repath``, each latecomer of the group in turn (the latest first) gets
   the earliest lattice path home by then through the others' motion
   (:mod:`planner.optimise.repath`). Where the latecomer's own path is the
   limit, that is what gets it home sooner;
4. the table with the tier's rows replaced is verified
   (:func:`planner.verify.verify`), and kept if it ends sooner; where it
   fails, the tier is tried again on the ``fine_dt_s`` grid with the pairs
   that collided asked their full margin (up to ``verify_retries`` times). Then
   the next tier; where one fails, the next smaller step of ``gaps``; until
   ``rounds`` tiers or ``qp_budget`` QPs.

A tier's groups are solved side by side in the plan's workers (the result
does not depend on their number: a group's problem depends only on the rows
near it, one next to rows an earlier group moved is solved again, and only
the QPs of the solutions used count; once a group fails, the later ones are
dropped). Each QP takes 0.05-0.5 s, most of OSQP's iterations spent where the
steps sit at the velocity limit; knots 0.2 s apart give about the plans of a
0.1 s grid in a fraction of the time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..io.export import CommandTable
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Scenario
from ..verification import VerifyResult, VerifySettings, verify
from ..workers import Workers
from .catchup_qp import (
    STILL_DEG_S,
    CatchUpSettings,
    asked_mm,
    blocking_rows,
    build_catch_up,
    finish_times,
    next_tier,
    solve_catch_up,
)
from .nlp import solve_catch_up_nlp
from .repath import repath
from .settings import RefineSettings


class TierStatus(Enum):
    """How a tier ended: CAUGHT (its table verified), NO_SOLUTION (a group found no
    trajectory by the tier's end), VERIFICATION_FAILED (its table failed
    verification: tried again on the finer grid)."""

    CAUGHT = "caught"
    NO_SOLUTION = "no_solution"
    VERIFICATION_FAILED = "verification_failed"


@dataclass(frozen=True)
class Tier:
    """One tier's outcome: its status, the table and its verification (CAUGHT
    only), a line per try, the QPs solved, and the pairs (rows, i < j) that collided
    where verification failed."""

    status: TierStatus
    caught: tuple[CommandTable, VerifyResult] | None
    lines: list[str]
    qps: int
    collided: np.ndarray


#: No pairs (rows, i < j).
_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


@dataclass(frozen=True)
class CatchUpResult:
    """The table (the one given where no tier was caught up), what was done (a
    line per try), the QPs solved, and the verification of the table (that of
    its last tier; None where it is the one given)."""

    table: CommandTable
    tries: tuple[str, ...]
    qps: int
    wall_time_s: float
    verification: VerifyResult | None = None

    @property
    def detail(self) -> str:
        return "; ".join(self.tries) if self.tries else "no tier to catch up"


def replaced(table: CommandTable, rows: np.ndarray, times: np.ndarray, q: np.ndarray,
             amax: np.ndarray) -> CommandTable:
    """``table`` with rows ``rows`` (R,) moving on the knots (times (K,) s, q (K, R,
    2) deg) instead, every row ending at the new makespan: the later of the grid's
    end and when the other rows may rest (:func:`finish_times`, with
    accelerations ``amax`` (N, 2) deg/s^2). The other rows keep their knots up
    to the end of their last move, then rest until the makespan (a knot there
    where they ended before it). Vectorised over the table's knots."""
    n, counts = table.n, table.knot_counts
    finish = finish_times(table, amax)
    free = np.zeros(n, dtype=bool)
    free[rows] = True
    makespan = max(float(times[-1]), float(finish[~free].max(initial=0.0)))
    # The fixed rows' knots kept: up to the end of the last interval they move in.
    owner = np.repeat(np.arange(n), counts)
    local = np.arange(len(table.t_s)) - table.offsets[owner]
    step = np.abs(np.diff(table.q_deg, axis=0))
    moving = (owner[1:] == owner[:-1]) & (
        np.maximum(step[:, 0], step[:, 1]) > STILL_DEG_S * np.diff(table.t_s))
    last = np.full(n, -1)
    np.maximum.at(last, owner[:-1], np.where(moving, local[:-1], -1))
    kept = np.where(free, 0, np.maximum(last + 2, 1))
    keep = local < kept[owner]
    # Each row's own knots (fixed: kept; free: the grid's), then a rest knot at
    # the makespan where they end before it (or have a single knot).
    k_count = len(times)
    end_t = np.where(free, float(times[-1]), table.t_s[table.offsets[:-1] + kept - 1])
    rest = (end_t < makespan - 1e-9) | (np.where(free, k_count, kept) == 1)
    column = np.full(n, -1)
    column[rows] = np.arange(len(rows))
    f_rows = np.flatnonzero(free)
    t_free = np.tile(times, len(f_rows))
    q_free = q[:, column[f_rows]].transpose(1, 0, 2).reshape(-1, 2)
    last_q = np.where(free[:, None], q[-1, np.maximum(column, 0)],
                      table.q_deg[table.offsets[:-1] + kept - 1])
    r_rows = np.flatnonzero(rest)
    row_of = np.concatenate([owner[keep], np.repeat(f_rows, k_count), r_rows])
    order = np.argsort(row_of, kind="stable")       # by row, each in its own order
    t_all = np.concatenate([table.t_s[keep], t_free, np.full(len(r_rows), makespan)])
    q_all = np.concatenate([table.q_deg[keep], q_free, last_q[r_rows]])
    new_counts = np.where(free, k_count, kept) + rest
    return CommandTable(table.ids, np.concatenate([[0], np.cumsum(new_counts)]),
                        t_all[order], q_all[order]).as_written()


def catch_up(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
             settings: CatchUpSettings | None = None,
             verify_settings: VerifySettings | None = None,
             workers: Workers | None = None, bound_s: float | None = None) -> CatchUpResult:
    """The verified ``table`` (rows in positioner order) with its latest tiers
    caught up where that verifies; see the module docstring. ``workers``: a
    tier's groups are solved side by side there (the same result as one after
    another, see :func:`_catch_tier`). ``bound_s``: the lower bound (s), if
    known; it stops once the table is within ``settings.enough`` times it."""
    t0 = time.perf_counter()
    st = settings or CatchUpSettings()
    pos = scenario.positioners
    tries: list[str] = []
    gaps, qps, checked = list(st.gaps), 0, None
    for _ in range(st.rounds):
        tier = next_tier(finish_times(table, pos.amax), gaps[0], st.max_rows)
        if tier is None or qps >= st.qp_budget or (
                bound_s is not None and table.makespan_s <= st.enough * bound_s):
            break
        out = _catch_tier(scenario, graph, table, *tier, st, verify_settings, workers)
        caught, lines, used, collided = out.caught, out.lines, out.qps, out.collided
        strict = _NO_PAIRS
        for retry in range(st.verify_retries):
            if out.status is not TierStatus.VERIFICATION_FAILED:
                break
            # Between knots as far apart as these, a pair can come closer than at
            # them: the tier again on a finer grid, the pairs that collided asked
            # their full margin.
            fine = replace(st, dt_s=min(st.dt_s, st.fine_dt_s))
            asked = np.unique(np.concatenate([strict, collided]), axis=0)
            if retry and len(asked) == len(strict):
                break       # (the same try again would fail the same way)
            strict = asked
            out = _catch_tier(scenario, graph, table, *tier, fine, verify_settings, workers,
                              strict)
            caught, collided = out.caught, out.collided
            lines += [f"on a {fine.dt_s:g} s grid, {len(strict)} pairs asked the "
                      f"{st.margin_mm:g} mm margin:"] + out.lines
            used += out.qps
        tries += lines
        qps += used
        if caught is not None and caught[0].makespan_s < table.makespan_s - 1e-3:
            table, checked = caught
        elif len(gaps) > 1:
            gaps.pop(0)         # a smaller step
        else:
            break
    return CatchUpResult(table, tuple(tries), qps, time.perf_counter() - t0, checked)


def _catch_tier(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
                late: np.ndarray, end_s: float, st: CatchUpSettings,
                verify_settings: VerifySettings | None, workers: Workers | None = None,
                strict: np.ndarray | None = None) -> Tier:
    """One tier: the latecomers ``late`` re-timed to end by ``end_s`` (s), a
    group of neighbours after another, each against the others as they are by
    then (:func:`_catch_group`). ``strict``:
    see :func:`build_catch_up`. Each group is first solved against the table as it
    was (side by side, ahead, where there are ``workers``); a group whose free rows
    then neighbour rows that a group before it moved is solved again, against the
    table as it is by then. Only the QPs of the solutions used count, and once a
    group fails, the groups after it are dropped: the lines, the QPs and the result
    are the same whatever the workers."""
    pos = scenario.positioners
    groups = _linked_groups(graph, late)
    calls = [(scenario, graph, table, g, end_s, st, strict) for g in groups]
    ahead = [workers.submit(_catch_group, *args) for args in calls] \
        if workers is not None and workers.parallel(len(groups)) else []
    lines: list[str] = []
    before, qps = table.makespan_s, 0
    moved = np.zeros(pos.n, dtype=bool)
    try:
        for k, group in enumerate(groups):
            out = ahead[k].result() if ahead else _catch_group(*calls[k])
            if out.free is not None and moved[graph.with_neighbours(out.free)].any():
                out = _catch_group(scenario, graph, table, group, end_s, st, strict)
            qps += out.qps
            lines += out.lines
            if out.q is None or out.times is None or out.free is None:
                return Tier(TierStatus.NO_SOLUTION, None, lines, qps, _NO_PAIRS)
            table = replaced(table, out.free, out.times, out.q, pos.amax)
            moved[out.free] = True
    finally:
        # The groups not yet solved are not wanted: those not started are
        # cancelled, and those under way stopped (they would hold up the next
        # tier's groups).
        running = [job for job in ahead if not job.cancel() and not job.done()]
        if running and workers is not None:
            workers.abandon()
    checked = verify(scenario, table, verify_settings)
    if not checked.ok:
        return Tier(TierStatus.VERIFICATION_FAILED, None,
                    lines + [f"verification failed ({len(checked.violations)} violations, "
                             f"the first {_first(checked)})"], qps, _collided(table, checked))
    lines[-1] += f"; {len(late)} latecomers by {end_s:.2f} s: {before:.2f} -> " \
                 f"{table.makespan_s:.2f} s"
    return Tier(TierStatus.CAUGHT, (table, checked), lines, qps, _NO_PAIRS)


def _collided(table: CommandTable, checked: VerifyResult) -> np.ndarray:
    """(M, 2) rows of ``table``, i < j: the pairs of positioners that ``checked``
    (its verification) found colliding."""
    ids = [(v.positioner, v.other) for v in checked.violations if v.kind == "collision"]
    rows = table.rows_of(np.array(ids, dtype=np.int64).reshape(-1)).reshape(-1, 2)
    return np.sort(rows, axis=1)


def _linked_groups(graph: NeighbourGraph, rows: np.ndarray) -> list[np.ndarray]:
    """``rows`` split into groups of neighbours (connected in ``graph``)."""
    member = np.zeros(graph.n, dtype=bool)
    member[rows] = True
    pairs = graph.pairs[member[graph.pairs[:, 0]] & member[graph.pairs[:, 1]]]
    local = np.searchsorted(rows, pairs)
    adj = sp.coo_matrix((np.ones(len(pairs)), (local[:, 0], local[:, 1])),
                        shape=(len(rows), len(rows)))
    count, label = connected_components(adj, directed=False)
    return [rows[label == c] for c in range(count)]


@dataclass(frozen=True)
class _GroupCaught:
    """One group's catch-up: its free rows (R,) and their knots q (K, R, 2) deg at
    the grid's ``times`` (K,) s (q None where it stayed short of clearance), a
    line per try, the QPs solved."""

    free: np.ndarray | None
    times: np.ndarray | None
    q: np.ndarray | None
    lines: list[str]
    qps: int


def _catch_group(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
                 late: np.ndarray, end_s: float, st: CatchUpSettings,
                 strict: np.ndarray | None = None) -> _GroupCaught:
    """The latecomers ``late`` (neighbours) re-timed to end by ``end_s`` (s),
    freeing the fixed rows they stay short of clearance to, up to ``st.widen``
    times (while at most ``st.max_free`` rows are free), where that gets clear
    (not yet verified); where it does not, with ``st.repath`` (and no
    ``strict`` pairs), on new lattice paths instead (:func:`_repathed`). Runs
    in a worker process, too."""
    pos = scenario.positioners
    name = f"{pos.ids[late].tolist()} by {end_s:.2f} s"
    free, lines, qps = late, [], 0
    problem = build_catch_up(pos, graph, table, late, free, end_s, st, strict)
    if st.free_blocking and problem is not None:
        more = blocking_rows(pos, problem.q, problem.pairs, asked_mm(pos, problem, st.margin_mm),
                         late, RefineSettings(margin_mm=st.margin_mm))
        if len(more):
            free = np.union1d(free, more)
            problem = build_catch_up(pos, graph, table, late, free, end_s, st, strict)
    for _ in range(st.widen + 1):
        if problem is None:
            lines.append(f"{name}: their moves alone take longer")
            break
        out = solve_catch_up(pos, graph, problem, st)
        qps += out.qps
        line = (f"{name}, {len(free)} free: {out.qps} QPs, min clearance {out.worst_mm:.3f} mm"
                + (" (a QP found no solution)" if out.qp_failed else ""))
        if out.ok:
            return _GroupCaught(free, problem.times, out.q[:, free], lines + [line], qps)
        lines.append(line)
        if st.nlp:
            nlp = solve_catch_up_nlp(pos, graph, problem, st)
            line = (f"{name}, {len(free)} free: IPOPT ({nlp.qps} solves), min clearance "
                    f"{nlp.worst_mm:.3f} mm")
            if nlp.ok:
                return _GroupCaught(free, problem.times, nlp.q[:, free], lines + [line], qps)
            lines.append(line)
        if not len(out.blocking) or len(free) + len(out.blocking) > st.max_free:
            break
        free = np.union1d(free, out.blocking)
        problem = build_catch_up(pos, graph, table, late, free, end_s, st, strict)
    if st.repath and strict is None:
        return _repathed(scenario, graph, table, late, end_s, st, name, lines, qps)
    return _GroupCaught(None, None, None, lines, qps)


def _repathed(scenario: Scenario, graph: NeighbourGraph, table: CommandTable,
              late: np.ndarray, end_s: float, st: CatchUpSettings, name: str,
              lines: list[str], qps: int) -> _GroupCaught:
    """The latecomers ``late`` on new lattice paths home by ``end_s`` (s), the
    latest first (:func:`planner.repath.repath`), where each finds one (else
    no knots); after the tries ``lines`` that solved ``qps`` QPs. A fallback:
    a lattice search is no cheaper than a QP, and the QPs keep each path's
    shape."""
    pos = scenario.positioners
    order = late[np.argsort(-finish_times(table, pos.amax)[late], kind="stable")]
    paths = repath(scenario, graph, table, order, end_s, st.fine_dt_s, st.margin_mm,
                   st.lattice, st.limit_margin)
    if paths is None:
        return _GroupCaught(None, None, None, lines + [f"{name}: no lattice paths"], qps)
    return _GroupCaught(order, *paths, lines + [f"{name}: lattice paths"], qps)


def _first(checked) -> str:
    v = checked.violations[0]
    return f"{v.kind} of {v.positioner}" + ("" if v.other is None else f" and {v.other}") \
        + f" at {v.t_s:.2f} s"
