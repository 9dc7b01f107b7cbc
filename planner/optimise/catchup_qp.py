"""The catch-up's problem and QP: the rows that end a plan last, on a time grid of
their own with everyone else fixed, their knots moved earlier where clearance allows
(one OSQP problem per group of linked rows, built once and updated)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..io.export import CommandTable
from ..model.errors import SettingsError
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners
from ..search.lattice import LatticeSettings
from ..search.settings import TIGHTEN_LATTICE
from .clearance import EXACT_BELOW_MM, clearances, exact_rows_below, needed_clearance
from .scp import (
    SECOND,
    STEP,
    difference_rows,
    group_rows,
    group_setup,
    solve_with_duals,
)
from .settings import RefineSettings

#: Joint speed (deg/s) under which an interval of a table counts as a wait.
STILL_DEG_S = 1e-3


#: Fraction of the acceleration limits that a stop into the rest may use
#: (:func:`finish_times`).
SETTLE_MARGIN = 0.99


@dataclass(frozen=True)
class CatchUpSettings:
    """active; min_ratio: plans over this times the lower bound get it; enough:
    it stops once within this times the bound; dt_s: the grid's spacing (s, at
    most), fine_dt_s: a tier's again where its table fails verification (a
    pair closer between the knots than at them); margin_mm: clearance asked
    beyond the buffers at the
    grid's knots and midpoints; gaps: a tier is what ends in the last gaps[0] of the
    makespan, the next step of them used once a tier fails; max_rows:
    latecomers in a tier, at most; rounds: tiers, at most; qp_budget: QPs, at
    most (a tier under way is finished); iterations: QPs per try, and
    patience: QPs in a row without gain before it gives up; widen: tries with
    the fixed rows it stays short of clearance to freed, while at most
    max_free rows are free; free_blocking: free those of the warm start from
    the first try; trust_deg: each QP's trust region; limit_margin: fraction
    of the motor limits the knots use (OSQP's tolerance comes out of it);
    smooth, proximal: weights of the second differences and of the step from
    the last iterate in the objective; eps: OSQP's tolerance; repath: a
    group the QPs leave short of clearance is given new lattice paths
    (:mod:`planner.repath`, on the ``fine_dt_s`` grid, with ``lattice``: by
    default the schedule's tightening lattice, which moves late rows earlier
    the same way, pieces of up to 12 steps of 30 deg); verify_retries: tries of a
    tier again after its table failed verification (on the finer grid, the pairs
    that collided asked their full margin); nlp: a group the QPs leave short of
    clearance is solved again as one nonlinear program (:mod:`planner.optimise.nlp`,
    CasADi and IPOPT, exact smooth clearances) before it is given new paths (off by
    default: a tier it catches can leave the next tiers less room, and the plan
    longer, as on moons-batch2-0250; the minimum-time stage after the catch-up uses
    the same NLP)."""

    active: bool = True
    min_ratio: float = 1.2
    dt_s: float = 0.2
    fine_dt_s: float = 0.1
    margin_mm: float = 0.3
    gaps: tuple[float, ...] = (0.1, 0.03, 0.01)
    max_rows: int = 64
    rounds: int = 40
    iterations: int = 30
    patience: int = 5
    widen: int = 3
    trust_deg: float = 10.0
    free_blocking: bool = True
    qp_budget: int = 100
    enough: float = 1.3
    max_free: int = 24
    limit_margin: float = 0.97
    smooth: float = 0.001
    proximal: float = 1.0
    eps: float = 1e-3
    repath: bool = True
    lattice: LatticeSettings = TIGHTEN_LATTICE
    verify_retries: int = 2
    nlp: bool = False

    def __post_init__(self) -> None:
        if not self.gaps or not all(0 < g < 1 for g in self.gaps):
            raise SettingsError("catch_up gaps", self.gaps, "must be in (0, 1)")
        for name in ("dt_s", "fine_dt_s", "margin_mm"):
            if not getattr(self, name) > 0:
                raise SettingsError(f"catch_up {name}", getattr(self, name), "must be > 0")
        for name in ("max_rows", "rounds", "iterations", "qp_budget"):
            if getattr(self, name) < 1:
                raise SettingsError(f"catch_up {name}", getattr(self, name), "must be >= 1")
        if not 0 < self.limit_margin <= 1:
            raise SettingsError("catch_up limit_margin", self.limit_margin, "must be in (0, 1]")


@dataclass(frozen=True)
class CatchUpProblem:
    """What one try works with: the latecomers ``late`` (rows), the rows free to
    move ``free`` (the latecomers, maybe with neighbours), the grid's knot
    times (K,) s from 0 to ``end_s``, and its knots q (K, N, 2) deg: everybody
    at the table's motion (only the free rows' neighbours: the others are 0), the
    free rows at their warm starts; ``until`` (F,):
    the knot from which each free row rests on its goal (the latecomers from the
    last, the others from where they ended before); ``pairs`` (P, 2): the
    neighbour pairs of the free rows, and ``had_mm`` (P,): their least
    clearance in the table (at knots and midpoints of a grid as fine over its
    whole motion), which is all that a pair is asked to keep where its margin
    is more."""

    late: np.ndarray
    free: np.ndarray
    times: np.ndarray
    q: np.ndarray
    until: np.ndarray
    pairs: np.ndarray
    had_mm: np.ndarray

    @property
    def end_s(self) -> float:
        return float(self.times[-1])


def finish_times(table: CommandTable, amax: np.ndarray) -> np.ndarray:
    """(N,) s: when each positioner of ``table`` (rows in positioner order, with
    accelerations ``amax`` (N, 2) deg/s^2) has made its last move and may rest:
    the end of that move, or later where it ends at speed. (A table may stop a
    move at once before a long rest: the spec's finite differences spread the
    stop over half the rest. The rest after it is then kept long enough.)"""
    owner = np.repeat(np.arange(table.n), table.knot_counts)
    h = np.diff(table.t_s)
    step = np.abs(np.diff(table.q_deg, axis=0))
    moving = (owner[1:] == owner[:-1]) & (np.maximum(step[:, 0], step[:, 1]) > STILL_DEG_S * h)
    # The last moving interval of each row: the largest index flagged in its range.
    index = np.where(moving, np.arange(len(h)), -1)
    last = np.full(table.n, -1)
    np.maximum.at(last, owner[:-1], index)
    out = np.zeros(table.n)
    rows = np.flatnonzero(last >= 0)
    k = last[rows]
    speed = step[k] / h[k][:, None]
    stop = (2.0 * speed / (SETTLE_MARGIN * amax[rows])).max(axis=1) - h[k]
    out[rows] = table.t_s[k + 1] + np.maximum(stop, 0.0)
    return out


def next_tier(finish: np.ndarray, gap: float, max_rows: int) -> tuple[np.ndarray, float] | None:
    """The latest tier of ``finish`` (N,) s: the rows that end after ``gap`` of
    the makespan before it, and that time (s); or, where there are more than
    ``max_rows`` of those, the ``max_rows`` latest and when the next ends. None
    where the next ends at the makespan."""
    order = np.argsort(-finish, kind="stable")
    end_s = finish[order[0]] * (1.0 - gap)
    m = int((finish > end_s).sum())
    if m > max_rows:
        m, end_s = max_rows, finish[order[max_rows]]
    if m >= len(order) or end_s >= finish[order[0]]:
        return None
    return np.sort(order[:m]), float(end_s)


def squeezed(t: np.ndarray, q: np.ndarray, vmax: np.ndarray, end_s: float,
             times: np.ndarray) -> np.ndarray | None:
    """The motion of knots (t (m,) s, q (m, 2) deg) sped up to end at ``end_s``,
    sampled at ``times`` (K,) s: (K, 2) deg. Each interval keeps the time it
    needs at ``vmax`` (2,) deg/s and loses the same fraction of the rest (a
    wait all of it can go). None where the path at full speed takes longer."""
    h = np.diff(t)
    need = (np.abs(np.diff(q, axis=0)) / vmax).max(axis=1, initial=0.0)
    moving = np.flatnonzero(need > STILL_DEG_S / vmax.max() * h)
    if not len(moving):
        return np.repeat(q[:1], len(times), axis=0)
    h, need = h[:moving[-1] + 1], need[:moving[-1] + 1]   # trailing rest is not a wait
    spare = h - np.minimum(need, h)
    if need.sum() > end_s:
        return None
    scale = 0.0 if spare.sum() == 0 else min(1.0, (end_s - need.sum()) / spare.sum())
    t_new = np.concatenate([[0.0], np.cumsum(h - (1.0 - scale) * spare)])
    q_kept = q[:len(t_new)].copy()
    q_kept[-1] = q[-1]       # (where the last moves were too slow to count, their end)
    return np.stack([np.interp(times, t_new, q_kept[:, j]) for j in range(2)], axis=1)


def build_catch_up(pos: Positioners, graph: NeighbourGraph, table: CommandTable,
                   late: np.ndarray, free: np.ndarray, end_s: float,
                   settings: CatchUpSettings, strict: np.ndarray | None = None
                   ) -> CatchUpProblem | None:
    """The try of re-timing rows ``free`` (which hold the latecomers ``late``) of
    ``table`` (rows in positioner order) to end by ``end_s`` (s); None where a
    free row's moves alone take longer than that. Pairs (rows, i < j) of
    ``strict`` (M, 2), if given, are asked their full margin, however close
    they were in the table (they collided between the knots of a try that
    asked less: see :func:`catch_up`)."""
    k_count = max(3, int(np.ceil(end_s / settings.dt_s)) + 1)
    times = np.linspace(0.0, end_s, k_count)
    # Only the free rows and their neighbours are looked at (the others stay 0).
    near = graph.with_neighbours(free)
    q = np.zeros((k_count, pos.n, 2))
    q[:, near] = table.sample(times, near)
    finish = finish_times(table, pos.amax)
    until = np.empty(len(free), dtype=np.int64)
    ramp = float((pos.vmax[free] / pos.amax[free]).max())
    for a, r in enumerate(free):
        own = min(end_s, float(finish[r]) + ramp)
        # At the speeds the QP allows, resting for the last interval; where that
        # is too fast, at full speed (the QP then finds what it can).
        warm = squeezed(*table.knots(int(r)), pos.vmax[r] * settings.limit_margin,
                        own - (times[1] - times[0]), times)
        if warm is None:
            warm = squeezed(*table.knots(int(r)), pos.vmax[r], own, times)
        if warm is None:
            return None
        q[:, r] = warm
        # (The last interval is a rest: the spec's finite differences see the stop
        # into it spread over it, so the makespan can be the grid's end.)
        until[a] = min(k_count - 2, int(np.ceil(own / (times[1] - times[0]) - 1e-9)))
    pairs = graph.pairs[np.isin(graph.pairs, free).any(axis=1)]
    # Sampled dt_s apart from 0 to the makespan or just past it (where all rest):
    # the same samples of these rows whatever the other rows do to the makespan,
    # so a group's problem does not depend on the groups solved before it.
    before = np.zeros((max(3, int(np.ceil(table.makespan_s / settings.dt_s - 1e-9)) + 1),
                       pos.n, 2))
    before[:, near] = table.sample(settings.dt_s * np.arange(len(before)), near)
    had = clearances(pos, before, pairs, EXACT_BELOW_MM).min(axis=0, initial=np.inf)
    if strict is not None and len(strict):
        had[pair_rows_in(pairs, strict, pos.n)] = np.inf
    return CatchUpProblem(np.asarray(late), np.asarray(free), times, q, until, pairs, had)


def pair_rows_in(pairs: np.ndarray, some: np.ndarray, n: int) -> np.ndarray:
    """(P,) bool: which ``pairs`` (P, 2) rows, i < j, are among ``some`` (M, 2)."""
    return np.isin(pairs[:, 0] * n + pairs[:, 1], some[:, 0] * n + some[:, 1])


@dataclass(frozen=True)
class CatchUpSolve:
    """One try's outcome: the grid's knots q (K, N, 2) deg (the best iterate),
    whether every clearance of the free rows holds half its need at knots and
    midpoints, the QPs solved, their worst clearance (mm), the fixed rows of
    the pairs that stayed short of their need (those to free next), and
    whether a QP failed (OSQP found no solution: the rows cannot keep the
    limits and end in time, or it ran out of iterations)."""

    q: np.ndarray
    ok: bool
    qps: int
    worst_mm: float
    blocking: np.ndarray
    qp_failed: bool = False


def solve_catch_up(pos: Positioners, graph: NeighbourGraph, problem: CatchUpProblem,
                   settings: CatchUpSettings) -> CatchUpSolve:
    """SCP on the problem's free rows, the others fixed (see the module
    docstring); it gives up after ``settings.patience`` QPs in a row that do
    not raise the worst clearance by ``RefineSettings.stall_gain_mm``."""
    q, group = problem.q.copy(), problem.free
    st = RefineSettings(margin_mm=settings.margin_mm, trust_deg=settings.trust_deg,
                        eps=settings.eps)
    su = group_setup(pos, graph, q, group, st)
    assert np.array_equal(su.pairs, problem.pairs)
    su = su._replace(need=asked_mm(pos, problem, settings.margin_mm))
    h = problem.times[1] - problem.times[0]
    alim = pos.amax[group] * settings.limit_margin * h * h
    limits = [difference_rows(q[:, group], STEP, pos.vmax[group] * settings.limit_margin * h),
              difference_rows(q[:, group], SECOND, alim)]
    lo_rng, hi_rng = rest_bounds(q, group, problem.until, su.lo_rng, su.hi_rng, alim)
    # The warm start is clear or not, but it need not keep the limits: the
    # first QP makes it (and every iterate after it) keep them.
    best, best_worst, gained, qps, y_fixed, failed = q, -np.inf, 0, 0, None, False
    while qps < settings.iterations:
        c_rows, c_lo, worst = group_rows(pos, q, su, st, always=qps == 0)
        if qps and worst > best_worst + st.stall_gain_mm:
            gained = qps
        if qps and worst > best_worst:
            best, best_worst = q, worst
        if c_rows is None or c_lo is None:
            return CatchUpSolve(q, True, qps, worst, group[:0])
        if qps - gained >= settings.patience:
            break
        x_cur = q[1:-1, group].reshape(-1)
        x, y_fixed = catch_up_qp(su, limits, c_rows, c_lo, np.maximum(lo_rng, x_cur - st.trust_deg),
                         np.minimum(hi_rng, x_cur + st.trust_deg), x_cur, st, settings.smooth,
                         settings.proximal, y_fixed)
        qps += 1
        if x is None:
            failed = True
            break
        q = q.copy()
        q[1:-1, group] = np.clip(x.reshape(-1, len(group), 2), su.rng[None, :, :, 0],
                                 su.rng[None, :, :, 1])
        for a, r in enumerate(group):   # OSQP keeps the rest to its tolerance only
            q[problem.until[a]:, r] = q[-1, r]
    else:
        _, _, worst = group_rows(pos, q, su, st)
        if worst > best_worst:
            best, best_worst = q, worst
    if not np.isfinite(best_worst):     # no QP: (the first failed)
        best_worst = worst
    return CatchUpSolve(best, False, qps, best_worst,
                        blocking_rows(pos, best, su.pairs, su.need, group, st), failed)


#: Clearance (mm) a pair is asked for at least where it had less in the table
#: (unless the grid's ends are closer). What a pair "had" is sampled at the
#: grid's midpoints, chords that the table does not run: below its true least
#: clearance, even below 0. Asked 0, OSQP's tolerance can leave such a pair a
#: hair short of 0, and the tier fails.
HAD_FLOOR_MM = 0.01


def asked_mm(pos: Positioners, problem: CatchUpProblem, margin_mm: float) -> np.ndarray:
    """(P,) mm: the clearance each of the problem's pairs is asked for, the
    margin (less where the grid's ends are closer: :func:`planner.refine._need`),
    or what the pair had in the table if that is less, HAD_FLOOR_MM at least."""
    return np.minimum(needed_clearance(pos, problem.q, problem.pairs, margin_mm),
                      np.maximum(problem.had_mm, HAD_FLOOR_MM))


def blocking_rows(pos: Positioners, q: np.ndarray, pairs: np.ndarray, need: np.ndarray,
                  group: np.ndarray, st: RefineSettings) -> np.ndarray:
    """The rows not in ``group`` of ``pairs`` (P, 2) whose clearance in grid q
    (K, N, 2) deg is short of half their ``need`` (P,) mm somewhere."""
    short = (clearances(pos, q, pairs, exact_rows_below(st)) < 0.5 * need).any(axis=0)
    involved = np.unique(pairs[short])
    return involved[~np.isin(involved, group)]


def rest_bounds(q: np.ndarray, group: np.ndarray, until: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                alim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The variables' bounds (interior knots x group x 2, knot-major) with each
    member resting on its goal from knot ``until`` (G,) on, and its first step
    and its last (into that rest) within ``alim`` (G, 2) deg, as if it rested
    before the start and after the end."""
    k_count, g = q.shape[0], len(group)
    lo, hi = lo.reshape(k_count - 2, g, 2).copy(), hi.reshape(k_count - 2, g, 2).copy()
    for a, r in enumerate(group):
        end = int(min(until[a], k_count - 1))
        goal = q[-1, r]
        lo[end - 1:, a], hi[end - 1:, a] = goal, goal      # variable k is knot k + 1
        for k, ref in ((0, q[0, r]), (end - 2, goal)):
            if 0 <= k < k_count - 2:
                lo[k, a] = np.maximum(lo[k, a], ref - alim[a])
                hi[k, a] = np.minimum(hi[k, a], ref + alim[a])
    return lo.reshape(-1), hi.reshape(-1)


def catch_up_qp(su, limits: list, c_rows: sp.csc_matrix, c_lo: np.ndarray, lo: np.ndarray,
                hi: np.ndarray, x_cur: np.ndarray, st: RefineSettings, smooth: float,
                proximal: float, y_fixed: np.ndarray | None
               ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """One QP around x_cur: the smoothness objective (times ``smooth``) and
    ``proximal`` |x - x_cur|^2, variables within [lo, hi], the difference
    ``limits`` hard, the clearance rows with slacks. Its variables are the
    steps from x_cur, so that OSQP's tolerance, relative to the largest row,
    is small beside the limits at the grid's spacing (absolute angles reach
    360 deg). Warm-started at the duals ``y_fixed`` of the rows before the
    clearance rows (the same in every QP of a group), where given (fewer OSQP
    iterations). Returns x and those duals, or
    None twice."""
    n_var, n_c = su.n_var, c_rows.shape[0]
    eye_c = sp.identity(n_c, format="csc")
    blocks = [sp.hstack([sp.identity(n_var, format="csc"), sp.csc_matrix((n_var, n_c))])]
    l_all, u_all = [lo - x_cur], [hi - x_cur]
    for rows, r_lo, r_hi in limits:
        at = rows @ x_cur
        blocks.append(sp.hstack([rows, sp.csc_matrix((rows.shape[0], n_c))]))
        l_all.append(r_lo - at)
        u_all.append(r_hi - at)
    blocks += [sp.hstack([c_rows, eye_c]), sp.hstack([sp.csc_matrix((n_c, n_var)), eye_c])]
    l_all += [c_lo - c_rows @ x_cur, np.zeros(n_c)]
    u_all += [np.full(2 * n_c, np.inf)]
    p_full = su.p_mat + sp.triu(su.p_mat, k=1).T        # (p_mat holds the upper triangle)
    p_x = smooth * su.p_mat + sp.identity(n_var, format="csc") * (2.0 * proximal)
    p_all = sp.block_diag([p_x, sp.csc_matrix((n_c, n_c))]).tocsc()
    lin_x = smooth * (p_full @ x_cur + su.c_base - 2 * st.warm_weight * su.x_warm)
    lin = np.concatenate([lin_x, np.full(n_c, st.slack_penalty)])
    a_mat = sp.vstack(blocks).tocsc()
    fixed = a_mat.shape[0] - 2 * n_c        # the rows that every QP of the group shares
    y0 = None if y_fixed is None else np.concatenate([y_fixed, np.zeros(2 * n_c)])
    x, y, _ = solve_with_duals(p_all, lin, a_mat, np.concatenate(l_all),
                               np.concatenate(u_all), np.zeros(n_var + n_c), y0, st.eps)
    return (None, None) if x is None or y is None else (x_cur + x[:n_var], y[:fixed])
