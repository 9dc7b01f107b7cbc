"""Taking back what retiming stretches: after the window refinement, a clear
field trajectory's knots are retimed with one common time per knot
(:func:`planner.refine.knot_times`), so a positioner whose joint steps exceed the
grid's, or whose second differences exceed the acceleration limits, stretches
the intervals around them for the whole field. :func:`slow_down` and
:func:`smooth` remove that by SCP on the positioners concerned (neighbours
together, the others fixed), with the QP of :mod:`planner.refine`.

Groups are never neighbours of each other (neighbours flagged together form one
group), so each is refined on a cut of the field of its own (its rows and their
neighbours, :func:`_run_groups`), side by side in worker processes where there
are several; the result does not depend on the number of workers.
"""
from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners
from ..optimise.clearance import clearances, exact_rows_below
from ..optimise.scp import (
    SECOND,
    STEP,
    Group,
    difference_rows,
    group_rows,
    group_setup,
    solve_group,
)
from ..optimise.settings import RefineSettings
from ..workers import Workers, run_all

log = logging.getLogger(__name__)




def slow_down(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, step_max: np.ndarray,
              settings: RefineSettings | None = None, iterations: int = 4,
              workers: Workers | None = None) -> tuple[np.ndarray, int, int]:
    """Shorten the retimed motion of a clear field trajectory q (K, N, 2) deg
    whose joint steps exceed step_max (N, 2) deg: retiming gives interval k the
    duration of its largest step ratio (at least 1), so SCP on the positioners
    that exceed it (neighbours together, the others fixed) pays for each
    interval's ratio linearly, with clearances linearised as in
    :func:`planner.refine.refine`. An iterate is kept only if it shortens the
    motion and its true clearances still meet half their need. Each pass gives
    every group the others' ratios at the pass's start as its floor (the next
    pass sees their new speeds). ``workers``: see :func:`_run_groups`. Returns q,
    the positioners slowed, QPs solved."""
    st = settings or RefineSettings()
    fast = (np.abs(np.diff(q, axis=0)) - step_max[None]).max(axis=(0, 2), initial=0.0) > 1e-3
    groups = _linked(graph, fast)
    if not groups:
        return q, 0, 0
    qps = 0
    for _ in range(st.slow_passes):
        ratio = (np.abs(np.diff(q, axis=0)) / step_max[None]).max(axis=2)    # (K-1, N)
        q, outs = _run_groups(_slow_group, pos, graph, q, groups, workers, (step_max,),
                              [(floor, st, iterations) for floor in knot_floors(ratio, groups)])
        qps += sum(its for its, _ in outs)
        if not any(better for _, better in outs):
            break
    return q, int(fast.sum()), qps


def knot_floors(ratio: np.ndarray, groups: list[np.ndarray]) -> list[np.ndarray]:
    """Each group's floor (K-1,): per interval the largest ``ratio`` (K-1, N) of
    the rows outside it, at least 1. From each interval's largest few ratios (one
    more than the largest group has rows), found once for every group."""
    m = min(ratio.shape[1], max(len(g) for g in groups) + 1)
    top = np.argpartition(-ratio, m - 1, axis=1)[:, :m]                 # (K-1, m) rows
    order = np.argsort(-np.take_along_axis(ratio, top, axis=1), axis=1, kind="stable")
    top = np.take_along_axis(top, order, axis=1)                        # largest first
    values = np.take_along_axis(ratio, top, axis=1)
    floors = []
    for group in groups:
        outside = ~np.isin(top, group)
        first = np.argmax(outside, axis=1)          # the largest ratio outside the group
        best = np.where(outside.any(axis=1), values[np.arange(len(top)), first], 0.0)
        floors.append(np.maximum(best, 1.0))
    return floors


def _run_groups(job, pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
                groups: list[np.ndarray], workers: Workers | None, limits: tuple,
                extras: list[tuple]) -> tuple[np.ndarray, list]:
    """``job(pos, graph, q, group, *limits, *extra)`` for each group and its extra
    arguments (``extras``, in the order of ``groups``) on its
    own cut of the field: the group's rows and their neighbours (the rows its
    pairs involve), with ``limits`` ((N, 2) arrays) cut to them; in the workers
    where there are several groups. Returns q (K, N, 2) with each group's rows as
    its job left them (the first of its results), and each job's other results."""
    cuts = []
    for group, extra in zip(groups, extras, strict=True):
        rows = graph.with_neighbours(group)
        cuts.append((pos.subset(rows), graph.subgraph(rows)[0], q[:, rows],
                     np.searchsorted(rows, group), *(np.asarray(lim)[rows] for lim in limits),
                     *extra))
    outs = run_all(workers, job, cuts)
    q = q.copy()
    for group, args, out in zip(groups, cuts, outs, strict=True):
        q[:, group] = out[0][:, args[3]]
    return q, [out[1:] for out in outs]


def _linked(graph: NeighbourGraph, flagged: np.ndarray) -> list[np.ndarray]:
    """The flagged rows (N,) bool, in groups linked by the pairs among them."""
    rows = np.flatnonzero(flagged)
    both = graph.pairs[flagged[graph.pairs[:, 0]] & flagged[graph.pairs[:, 1]]]
    link = sp.coo_matrix((np.ones(len(both)), (both[:, 0], both[:, 1])),
                         shape=(graph.n, graph.n))
    _, label = connected_components(link, directed=False)
    return [rows[label[rows] == lab] for lab in np.unique(label[rows])]


def _attempt(pos: Positioners, q: np.ndarray, group: np.ndarray, x: np.ndarray, su: Group,
             st: RefineSettings, floor: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray | None, float]:
    """q with the group's knots from the QP solution x (clipped into the joint
    ranges), each pair's worst clearance (P,) mm if every one keeps its floor
    (default: half its need; else None), and the worst of them (mm)."""
    q_try = q.copy()
    q_try[1:-1, group] = np.clip(x[:su.n_var].reshape(q.shape[0] - 2, len(group), 2),
                                 su.rng[None, :, :, 0], su.rng[None, :, :, 1])
    worst = clearances(pos, q_try, su.pairs, exact_rows_below(st)).min(axis=0, initial=np.inf)
    floor = 0.5 * su.need if floor is None else floor
    return q_try, (worst if (worst >= floor).all() else None), float(worst.min(initial=np.inf))


def _ratios(q: np.ndarray, rows: np.ndarray | slice, step_max: np.ndarray) -> np.ndarray:
    """(K-1,) the largest joint step of ``rows`` over its limit, per interval."""
    return (np.abs(np.diff(q[:, rows], axis=0)) / step_max[rows][None]).max(axis=(1, 2),
                                                                            initial=0.0)


def _slow_group(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                step_max: np.ndarray, floor: np.ndarray, st: RefineSettings, iterations: int
                ) -> tuple[np.ndarray, int, bool]:
    """:func:`slow_down` of one group, each interval's duration at least ``floor``
    (K-1,) (the others' ratios): q with its rows slowed, the QPs solved, and
    whether it shortened the motion."""
    k_count, g = q.shape[0], len(group)
    n_t = k_count - 1
    su = group_setup(pos, graph, q, group, st)
    step = step_max[group]
    s_rows, s_lo, s_hi = difference_rows(q[:, group], STEP, step)
    # Step row r is interval r // 2g, joint step[a, j]: |step| <= step[a, j] tau_k.
    r_step = np.tile(step.reshape(-1), n_t)
    tau = sp.csc_matrix((r_step, (np.arange(len(r_step)), np.arange(len(r_step)) // (2 * g))),
                        shape=(len(r_step), n_t))
    tau_cur = np.maximum(floor, _ratios(q, group, step_max))        # each interval's, now
    cost0 = cost = float(tau_cur.sum())
    trust = st.trust_deg
    qps = 0
    for _ in range(iterations):
        x = _slow_qp(pos, q, group, su, st, (s_rows, s_lo + r_step, s_hi - r_step, tau), floor,
                     tau_cur, trust)
        qps += 1
        if x is None:
            break
        q_try, kept, worst = _attempt(pos, q, group, x, su, st)
        tau_try = np.maximum(floor, _ratios(q_try, group, step_max))
        cost_try = float(tau_try.sum())
        log.debug("slow group %d: QP %d cost %.2f -> %.2f, min clearance %.3f mm", g, qps,
                  cost, cost_try, worst)
        if kept is None or cost_try > cost - 1e-3:
            trust *= 0.5        # the linearisation went too far: a smaller step
            if trust < 0.5:
                break
            continue
        q, tau_cur, cost = q_try, tau_try, cost_try
        if cost <= floor.sum() + 1e-3:
            break
    return q, qps, cost < cost0 - 0.5


def _slow_qp(pos: Positioners, q: np.ndarray, group: np.ndarray, su: Group,
             st: RefineSettings, steps: tuple, floor: np.ndarray, tau0: np.ndarray,
             trust: float) -> np.ndarray | None:
    """One QP of :func:`_slow_group` around q: the new variables (x, then tau (K-1,)
    per interval, at least ``floor``, then the clearance slacks), or None where
    OSQP fails. ``steps``: the step rows, the bounds of |step| - step_max tau, and
    tau's matrix; ``tau0``: tau's warm start."""
    s_rows, lo_s, hi_s, tau = steps
    inf = np.full(s_rows.shape[0], np.inf)
    return _penalised_qp(pos, q, group, su, st, trust,
                         [(s_rows, -tau, -inf, hi_s), (s_rows, tau, lo_s, inf)],
                         floor, st.time_penalty, tau0)


def _penalised_qp(pos: Positioners, q: np.ndarray, group: np.ndarray, su: Group,
                  st: RefineSettings, trust: float, blocks: list, e_lo: np.ndarray,
                  e_penalty: float, e0: np.ndarray) -> np.ndarray | None:
    """The QP that :func:`slow_down` and :func:`smooth` solve around q: variables x
    (the group's knots, within the joint ranges and ``trust`` of q), E extra
    variables e (at least ``e_lo`` (E,), paid ``e_penalty`` each, warm start ``e0``)
    and one slack per linearised clearance row (paid ``st.slack_penalty``); ``blocks``:
    rows (a_x, a_e or None, lo, hi), lo <= a_x x + a_e e <= hi. The smoothness
    objective of :func:`refine`. Returns the solution, or None where OSQP fails."""
    n_var, n_e = su.n_var, len(e_lo)
    x_cur = q[1:-1, group].reshape(-1)
    c_rows, c_lo, _ = group_rows(pos, q, su, st, always=True)
    if c_rows is None or c_lo is None:      # (not with ``always``: rows, if none near)
        return None
    n_c = c_rows.shape[0]
    eye_c = sp.identity(n_c, format="csc")
    z = sp.csc_matrix
    a_mat = sp.vstack(
        [sp.hstack([sp.identity(n_var, format="csc"), z((n_var, n_e)), z((n_var, n_c))])]
        + [sp.hstack([a_x, z((a_x.shape[0], n_e)) if a_e is None else a_e,
                      z((a_x.shape[0], n_c))]) for a_x, a_e, _, _ in blocks]
        + [sp.hstack([c_rows, z((n_c, n_e)), eye_c]),
           sp.hstack([z((n_e, n_var)), sp.identity(n_e, format="csc"), z((n_e, n_c))]),
           sp.hstack([z((n_c, n_var + n_e)), eye_c])]).tocsc()
    lo = np.concatenate([np.maximum(su.lo_rng, x_cur - trust)] + [b[2] for b in blocks]
                        + [c_lo, e_lo, np.zeros(n_c)])
    hi = np.concatenate([np.minimum(su.hi_rng, x_cur + trust)] + [b[3] for b in blocks]
                        + [np.full(n_c + n_e + n_c, np.inf)])
    lin = np.concatenate([su.c_base - 2 * st.warm_weight * su.x_warm,
                          np.full(n_e, e_penalty), np.full(n_c, st.slack_penalty)])
    x, _ = solve_group(sp.block_diag([su.p_mat, z((n_e + n_c, n_e + n_c))]).tocsc(), lin, a_mat,
                  lo, hi, np.concatenate([x_cur, e0, np.zeros(n_c)]), st.eps, st.speedup_max_iter)
    return x




def smooth(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, accel_max: np.ndarray,
           step_max: np.ndarray, settings: RefineSettings | None = None, iterations: int = 4,
           workers: Workers | None = None) -> tuple[np.ndarray, int, int]:
    """Lower the second differences of a clear field trajectory q (K, N, 2) deg
    that exceed accel_max (N, 2) deg (a_max h^2 at the grid's spacing h), which
    retiming pays for by stretching the intervals around them for the whole
    field: SCP on the positioners that exceed it (neighbours together, the
    others fixed; not those with steps well beyond step_max (N, 2) deg, see
    ``smooth_step_slack``), steps within step_max, the excess paid for
    linearly, clearances linearised as in :func:`refine`. An iterate is kept
    only if it lowers the group's excess and each pair's true clearance still
    meets half its need (or stays where it was, if that is less). ``workers``:
    see :func:`_run_groups`. Returns q, the positioners smoothed, QPs solved."""
    st = settings or RefineSettings()
    within = (np.abs(np.diff(q, axis=0)) <= st.smooth_step_slack * step_max[None]).all(
        axis=(0, 2))
    rough = (excess_rows(q, accel_max) > 1e-3) & within
    if not rough.any():
        return q, 0, 0
    groups = _linked(graph, rough)
    q, outs = _run_groups(_smooth_group, pos, graph, q, groups, workers,
                          (accel_max, step_max), [(st, iterations)] * len(groups))
    return q, int(rough.sum()), sum(its for its, in outs)


def excess_rows(q: np.ndarray, accel_max: np.ndarray) -> np.ndarray:
    """(N,) the sum over interior knots and joints of second difference over its
    limit, less 1, where positive."""
    ratio = np.abs(np.diff(q, n=2, axis=0)) / accel_max[None]
    return np.maximum(ratio - 1.0, 0.0).sum(axis=(0, 2))


def _smooth_group(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                  accel_max: np.ndarray, step_max: np.ndarray, st: RefineSettings,
                  iterations: int) -> tuple[np.ndarray, int]:
    """:func:`smooth` of one group: q with its rows smoothed, and the QPs solved."""
    su = group_setup(pos, graph, q, group, st)
    limits = (difference_rows(q[:, group], STEP, step_max[group]),
              difference_rows(q[:, group], SECOND, accel_max[group]))
    cost = float(excess_rows(q[:, group], accel_max[group]).sum())
    # Each pair keeps half its need, or what it has if that is less.
    clear = clearances(pos, q, su.pairs, exact_rows_below(st)).min(axis=0, initial=np.inf)
    trust, qps = st.trust_deg, 0
    while qps < iterations and cost > 1e-3 and trust >= 0.5:
        x = _smooth_qp(pos, q, group, su, st, limits, trust)
        qps += 1
        if x is None:
            break
        q_try, kept, worst = _attempt(pos, q, group, x, su, st,
                                      np.minimum(0.5 * su.need, np.maximum(clear, 0.0)))
        cost_try = float(excess_rows(q_try[:, group], accel_max[group]).sum())
        log.debug("smooth group %d: QP %d excess %.2f -> %.2f, min clearance %.3f mm",
                  len(group), qps, cost, cost_try, worst)
        if kept is not None and cost_try < cost - 1e-3:
            q, cost, clear = q_try, cost_try, kept
        else:
            trust *= 0.5        # the linearisation went too far: a smaller step
    return q, qps


def _smooth_qp(pos: Positioners, q: np.ndarray, group: np.ndarray, su: Group,
               st: RefineSettings, limits: tuple, trust: float) -> np.ndarray | None:
    """One QP of :func:`_smooth_group` around q: the new variables (x, then the
    excess of each second difference, then the clearance slacks), or None where
    OSQP fails. ``limits``: the step rows and the second-difference rows, each
    with their bounds."""
    (s_rows, s_lo, s_hi), (a_rows, a_lo, a_hi) = limits
    n_a = a_rows.shape[0]
    eye_a, inf = sp.identity(n_a, format="csc"), np.full(n_a, np.inf)
    return _penalised_qp(pos, q, group, su, st, trust,
                         [(s_rows, None, s_lo, s_hi), (a_rows, -eye_a, -inf, a_hi),
                          (a_rows, eye_a, a_lo, inf)], np.zeros(n_a), st.accel_penalty,
                         np.zeros(n_a))


