"""One SCP group: the QP over a group's knots (smoothness and warm-start terms,
linearised clearance rows at knots and midpoints, joint ranges, trust region, step
limits) built once per group shape and solved by OSQP, again around each new iterate."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from ..model.geometry import (
    capsule_distance_gradient,
    elbow_jacobian,
    forward_kinematics,
    pair_clearance,
    segment_closest,
    tip_jacobian,
)
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners
from .clearance import needed_clearance, sample_poses
from .settings import RefineSettings

log = logging.getLogger(__name__)




@dataclass(frozen=True)
class GroupOutcome:
    """One group's refinement: its rows (the widened group where that won), their
    knots q (K, G, 2) deg, whether it got clear, QPs, size tried last, widened."""

    group: np.ndarray
    q: np.ndarray
    ok: bool
    iterations: int
    size: int
    widened: bool


def refine_group(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                 st: RefineSettings, step_max: np.ndarray | None, hold: int, can_widen: bool,
                 patient: bool, widen_deep: bool = True) -> GroupOutcome:
    """SCP on ``group``; if it stays in collision and ``can_widen``, again on the
    group with its neighbours, all free; unless ``patient``, both give up where
    they stall (runs in a worker process, too)."""
    q_new, its, good, worst = refine_group_once(pos, graph, q, group, st, step_max, hold,
                                            *((None, None) if patient or not can_widen
                                              else (st.stall_patience, st.narrow_deep_patience)))
    # A narrow group still deeper than stall_depth_mm wants a longer window more
    # than more positioners; unless ``widen_deep`` it is not widened.
    deep = not widen_deep and worst < -st.stall_depth_mm
    size, widened = len(group), not good and can_widen and not deep
    if widened:
        wider = graph.with_neighbours(group)
        q_wide, its_wide, good, _ = refine_group_once(
            pos, graph, q, wider, st, step_max, hold,
            *((None, None) if patient else (st.stall_patience, st.wide_deep_patience)))
        its, size = its + its_wide, len(wider)
        if good:
            q_new, group = q_wide, wider
    return GroupOutcome(group, q_new[:, group], good, its, size, widened)


class Group(NamedTuple):
    """What the SCP of one group works with: its rows' local index, membership
    mask (N,), the pairs (P, 2) that involve it and their need (P,) mm, the
    variable count (interior knots x rows x 2: knot k in 1..K-2, member a, joint j
    is variable ((k - 1) g + a) 2 + j), the smoothness P and linear term, the warm
    start x and the joint ranges (g, 2, 2) and their bounds per variable."""

    local: dict
    in_group: np.ndarray
    pairs: np.ndarray
    need: np.ndarray
    n_var: int
    p_mat: sp.csc_matrix
    c_base: np.ndarray
    x_warm: np.ndarray
    rng: np.ndarray
    lo_rng: np.ndarray
    hi_rng: np.ndarray
    fiducials: FiducialTerms | None = None


class FiducialTerms(NamedTuple):
    """The fiducials near a group: ``fiducials`` themselves, ``pairs`` (F, 2)
    ``[positioner row, fiducial row]`` and ``need`` (F,) mm beyond buffer plus radius:
    the margin, or what the pair has at the first or last knot where that is less (a
    pose the plan is given)."""

    fiducials: Fiducials
    pairs: np.ndarray
    need: np.ndarray


def group_setup(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                st: RefineSettings) -> Group:
    g, interior = len(group), q.shape[0] - 2
    in_group = np.zeros(pos.n, dtype=bool)
    in_group[group] = True
    pairs = graph.pairs[in_group[graph.pairs[:, 0]] | in_group[graph.pairs[:, 1]]]
    p_mat, c_base = smoothness_matrix(q.shape[0], g, q[:, group], st.warm_weight)
    rng = pos.joint_range[group]                                      # (g, 2, 2)
    return Group({int(r): a for a, r in enumerate(group)}, in_group, pairs,
                  needed_clearance(pos, q, pairs, st.margin_mm), interior * g * 2, p_mat, c_base,
                  q[1:-1, group].reshape(-1), rng, np.tile(rng[:, :, 0].reshape(-1), interior),
                  np.tile(rng[:, :, 1].reshape(-1), interior),
                  _fiducial_terms(pos, graph, q, in_group, st.margin_mm))


def _fiducial_terms(pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
                    in_group: np.ndarray, margin: float) -> FiducialTerms | None:
    if graph.fiducials is None or not len(graph.fiducial_pairs):
        return None
    pairs = graph.fiducial_pairs[in_group[graph.fiducial_pairs[:, 0]]]
    if not len(pairs):
        return None
    ends = _fiducial_clearance(pos, graph.fiducials, q[[0, -1]], pairs)[0][[0, 2]]
    return FiducialTerms(graph.fiducials, pairs, np.clip(ends.min(axis=0), 0.0, margin))


def _fiducial_clearance(pos: Positioners, fid: Fiducials, q: np.ndarray, pairs: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """At the samples (knots and midpoints) of q (K, N, 2) deg: each fiducial pair's
    clearance (H, F) mm, the closest point's place along the beta arm (H, F), the unit
    normal from the fiducial to it (H, F, 2), and the poses (H, F, 2) deg."""
    rows = pairs[:, 0]
    poses = sample_poses(q, np.arange(2 * len(q) - 1), rows)
    elbow, tip = forward_kinematics(pos.subset(rows), poses)
    centre = fid.xy[pairs[:, 1]][None]
    dist, at, _ = segment_closest(elbow, tip, centre, centre)    # a fiducial: a point
    gap = elbow + at[..., None] * (tip - elbow) - centre
    away = pos.base[rows][None] - centre
    normal = np.where(dist[..., None] > 1e-12, gap / np.maximum(dist, 1e-12)[..., None],
                      away / np.maximum(np.linalg.norm(away, axis=-1), 1e-12)[..., None])
    clear = dist - pos.buffer[rows][None] - fid.radius[pairs[:, 1]][None]
    return clear, at, normal, poses


def fiducial_rows(pos: Positioners, terms: FiducialTerms, q: np.ndarray, local: dict,
                  st: RefineSettings, n_var: int, always: bool = False
                  ) -> tuple[sp.csc_matrix | None, np.ndarray | None, float]:
    """Linearised rows keeping the group's beta arms off the fiducials of ``terms``
    (clearance >= need) at knots and midpoints where they come within ``near_mm``,
    their lower bounds, and the worst clearance (mm); rows None when every clearance
    already meets half its need (unless ``always``)."""
    clear, at, normal, poses = _fiducial_clearance(pos, terms.fiducials, q, terms.pairs)
    worst = float(clear.min(initial=np.inf))
    if not always and float((clear - 0.5 * terms.need[None]).min(initial=np.inf)) >= 0:
        return None, None, worst
    h, p = np.nonzero(clear < st.near_mm)
    rows = terms.pairs[p, 0]
    sub = pos.subset(rows)
    jac = ((1 - at[h, p])[:, None, None] * elbow_jacobian(sub, poses[h, p])
           + at[h, p][:, None, None] * tip_jacobian(sub, poses[h, p]))
    grad = np.einsum("pk,pkj->pj", normal[h, p], jac)
    dist = clear[h, p] + pos.buffer[rows] + terms.fiducials.radius[terms.pairs[p, 1]]
    matrix, const, kept = _linearised(q, h, [(rows, grad)], dist, local, pos.n, n_var)
    lo = (pos.buffer[rows[kept]] + terms.fiducials.radius[terms.pairs[p[kept], 1]]
          + terms.need[p[kept]] - const[kept])
    return matrix, lo, worst


def _linearised(q: np.ndarray, h: np.ndarray, terms: list[tuple[np.ndarray, np.ndarray]],
                dist: np.ndarray, local: dict, n: int, n_var: int
                ) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
    """Rows ``dist + sum grad . (x - q)`` over the samples ``h`` (M,) (knot h // 2, or
    the midpoint after it), each term (rows (M,), grad (M, 2) mm/deg) moving one arm:
    the matrix over the group's variables (only samples with a free term), the
    constant part (M,) mm and the samples kept."""
    k_count = q.shape[0]
    k, mid = h // 2, (h % 2).astype(bool)
    g = len(local)
    member = np.full(n, -1)
    member[list(local)] = list(local.values())
    const = dist.copy()
    cols, vals, owner = [], [], []
    w = np.where(mid, 0.5, 1.0)
    for row, grad in terms:
        a = member[row]
        for step in (0, 1):               # knot k, and k + 1 for a midpoint
            kk = k + step
            ok = (a >= 0) & (kk >= 1) & (kk <= k_count - 2) & (mid if step else True)
            for jj in range(2):
                g_val = w * grad[:, jj]
                const -= np.where(ok, g_val * q[kk.clip(0, k_count - 1), row, jj], 0.0)
                cols.append((((kk - 1) * g + a) * 2 + jj)[ok])
                vals.append(g_val[ok])
                owner.append(np.flatnonzero(ok))
    owner_all = np.concatenate(owner)
    kept = np.unique(owner_all)                           # samples with a free term
    row_of = np.searchsorted(kept, owner_all)
    matrix = sp.csc_matrix((np.concatenate(vals), (row_of, np.concatenate(cols))),
                           shape=(len(kept), n_var))
    return matrix, const, kept


def refine_group_once(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                      st: RefineSettings, step_max: np.ndarray | None = None, hold: int = 1,
                      patience: int | None = None, deep_patience: int | None = None
                     ) -> tuple[np.ndarray, int, bool, float]:
    """SCP on ``group`` (the others fixed): the refined q, the QPs solved,
    whether every clearance holds, and the worst clearance (mm) of the group's
    pairs in the q returned. ``patience``: give up after that many QPs in a
    row that do not raise the worst clearance by ``st.stall_gain_mm`` (once
    within ``st.stall_depth_mm`` of contact); ``deep_patience``: give up after that many QPs
    if it is still deeper than that."""
    k_count = q.shape[0]
    g = len(group)
    interior = k_count - 2
    su = group_setup(pos, graph, q, group, st)
    n_var = su.n_var
    p_mat, c_base, x_warm, rng = su.p_mat, su.c_base, su.x_warm, su.rng
    lo_rng, hi_rng = su.lo_rng, su.hi_rng
    if hold > 1:  # the knots next to the fixed ends are held too
        held = np.zeros((interior, 2 * g), dtype=bool)
        held[:hold - 1], held[interior - hold + 1:] = True, True
        held = held.reshape(-1)
        lo_rng = np.where(held, x_warm, lo_rng)
        hi_rng = np.where(held, x_warm, hi_rng)
    step = (np.full((g, 2), st.step_max_deg) if step_max is None
            else np.asarray(step_max, float)[group])
    step_rows, step_lo, step_hi = difference_rows(q[:, group], STEP, step)
    best_q, best_worst = q, -np.inf  # SCP with inexact QPs is not monotone: keep the best
    gained = 0          # the last QP after which the worst clearance rose enough
    for it in range(1, st.iterations + 1):
        x_cur = q[1:-1, group].reshape(-1)
        c_rows, c_lo, worst = group_rows(pos, q, su, st)
        if worst > best_worst + st.stall_gain_mm or best_worst < -st.stall_depth_mm:
            gained = it - 1
        if worst > best_worst:
            best_q, best_worst = q, worst
        if c_rows is None:
            return q, it - 1, True, worst
        if deep_patience is not None and best_worst < -st.stall_depth_mm \
                and it - 1 >= deep_patience:
            return best_q, it - 1, False, best_worst
        if patience is not None and it - 1 - gained >= patience:
            log.debug("group of %d: stalled at %.3f mm after %d QPs", g, best_worst, it - 1)
            return best_q, it - 1, best_worst >= 0, best_worst
        # One slack per clearance row (penalised linearly) keeps every QP feasible.
        n_c = c_rows.shape[0]
        eye_c = sp.identity(n_c, format="csc")
        a_mat = sp.vstack([
            sp.hstack([sp.identity(n_var, format="csc"), sp.csc_matrix((n_var, n_c))]),
            sp.hstack([step_rows, sp.csc_matrix((step_rows.shape[0], n_c))]),
            sp.hstack([c_rows, eye_c]),
            sp.hstack([sp.csc_matrix((n_c, n_var)), eye_c])]).tocsc()
        lo = np.concatenate([np.maximum(lo_rng, x_cur - st.trust_deg), step_lo, c_lo,
                             np.zeros(n_c)])
        hi = np.concatenate([np.minimum(hi_rng, x_cur + st.trust_deg), step_hi,
                             np.full(2 * n_c, np.inf)])
        p_all = sp.block_diag([p_mat, sp.csc_matrix((n_c, n_c))]).tocsc()
        lin = np.concatenate([c_base - 2 * st.warm_weight * x_warm,
                              np.full(n_c, st.slack_penalty)])
        eps = st.eps if worst >= -st.stall_depth_mm else max(st.eps, st.deep_eps)
        x, status = solve_group(p_all, lin, a_mat, lo, hi, np.concatenate([x_cur, np.zeros(n_c)]),
                                eps)
        if x is None:
            log.debug("group of %d: QP %d ended with status %r", g, it, status)
            return best_q, it, best_worst >= 0, best_worst
        q = q.copy()
        # OSQP meets bounds only to its tolerance: clip into the joint ranges.
        q[1:-1, group] = np.clip(x[:n_var].reshape(interior, g, 2),
                                 rng[None, :, :, 0], rng[None, :, :, 1])
    rows, _, worst = group_rows(pos, q, su, st)
    if rows is None:
        return q, st.iterations, True, worst
    if worst > best_worst:
        best_q, best_worst = q, worst
    return best_q, st.iterations, best_worst >= 0, best_worst


def group_rows(pos: Positioners, q: np.ndarray, su: Group, st: RefineSettings,
               always: bool = False) -> tuple[sp.csc_matrix | None, np.ndarray | None, float]:
    """The group's linearised rows: its pairs' clearances (:func:`clearance_rows`) and
    its fiducials' (:func:`fiducial_rows`), their lower bounds, and the worst true
    clearance (mm); rows None when every clearance meets half its need (unless
    ``always``)."""
    if su.fiducials is None:
        return clearance_rows(pos, q, su.pairs, su.need, su.local, st, su.n_var, always)
    f_rows, f_lo, f_worst = fiducial_rows(pos, su.fiducials, q, su.local, st, su.n_var,
                                          always)
    # Where the fiducials need rows, the pairs keep theirs too, met or not.
    rows, lo, worst = clearance_rows(pos, q, su.pairs, su.need, su.local, st, su.n_var,
                                     always or f_rows is not None)
    worst = min(worst, f_worst)
    if f_rows is None or f_lo is None or rows is None or lo is None:
        return rows, lo, worst
    return sp.vstack([rows, f_rows]).tocsc(), np.concatenate([lo, f_lo]), worst


def smoothness_matrix(k_count: int, g: int, qg: np.ndarray, w: float
                     ) -> tuple[sp.csc_matrix, np.ndarray]:
    """P (upper triangle) and the linear term of sum |second differences|^2 + w |x|^2
    over the interior knots, with the fixed first and last knots folded in."""
    d = sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(k_count - 2, k_count)).tocsc()
    d_int = d[:, 1:-1]
    fixed = d[:, [0, -1]]
    blk = sp.kron(d_int, sp.identity(2 * g))                          # rows: (k, a, j)
    ends = np.stack([qg[0].reshape(-1), qg[-1].reshape(-1)])          # (2, 2g)
    const = (fixed @ ends).reshape(-1)                                # (K-2) * 2g
    p_full = 2.0 * (blk.T @ blk) + 2.0 * w * sp.identity(blk.shape[1])
    lin = 2.0 * blk.T @ const
    return sp.triu(p_full).tocsc(), lin


#: Joint-space differences bounded between knots, as (knot offset, coefficient):
#: steps x_(k+1) - x_k, and second differences x_(k+1) - 2 x_k + x_(k-1).
STEP, SECOND = ((0, -1.0), (1, 1.0)), ((-1, 1.0), (0, -2.0), (1, 1.0))


def difference_rows(qg: np.ndarray, stencil: tuple, bound: np.ndarray
                     ) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
    """|sum_o c_o x_(k+o)| <= bound (g, 2) for every knot k of qg (K, g, 2) deg
    where the ``stencil`` ((o, c), ...) fits, rows ordered (k, member, joint) as
    :class:`Group` orders the variables; the first and last knots are fixed,
    folded into the bounds. Returns the rows and their lower and upper bounds."""
    k_count, g = qg.shape[:2]
    width = 2 * g
    offsets = [o for o, _ in stencil]
    centres = np.arange(-min(offsets), k_count - max(offsets))
    rows = np.arange(len(centres) * width)
    k = centres[rows // width]
    flat = qg.reshape(k_count, width)
    r_all, c_all, v_all = [], [], []
    const = np.zeros(len(rows))
    for o, c in stencil:
        kk = k + o
        free = (kk >= 1) & (kk <= k_count - 2)
        r_all.append(rows[free])
        c_all.append((kk[free] - 1) * width + rows[free] % width)
        v_all.append(np.full(int(free.sum()), c))
        const[~free] += c * flat[kk[~free], rows[~free] % width]
    a_mat = sp.csc_matrix((np.concatenate(v_all), (np.concatenate(r_all), np.concatenate(c_all))),
                          shape=(len(rows), (k_count - 2) * width))
    lim = np.tile(np.asarray(bound, float).reshape(-1), len(centres))
    return a_mat, -lim - const, lim - const


def clearance_rows(pos: Positioners, q: np.ndarray, pairs: np.ndarray, need: np.ndarray,
                   local: dict, st: RefineSettings, n_var: int, always: bool = False):
    """Linearised clearance rows (>= need (P,) mm) for near pairs at knots and
    midpoints, their lower bounds, and the worst true clearance (mm); rows None
    when every true clearance already meets half its need (unless ``always``).
    (Clearances are exact below near_mm; gradients are taken for the near
    samples only.)"""
    k_count = q.shape[0]
    if not len(pairs):
        return ((sp.csc_matrix((0, n_var)), np.zeros(0), np.inf) if always
                else (None, None, np.inf))
    rows_used, pl = np.unique(pairs, return_inverse=True)
    pl = pl.reshape(pairs.shape)
    sub = pos.subset(rows_used)
    qq = sample_poses(q, np.arange(2 * k_count - 1), rows_used)
    elbow, tip = forward_kinematics(sub, qq)
    clear_all = pair_clearance(sub, elbow, tip, pl, exact_below=st.near_mm)
    worst = float(clear_all.min(initial=np.inf))
    if not always and float((clear_all - 0.5 * need).min(initial=np.inf)) >= 0:
        return None, None, worst
    h, p = np.nonzero(clear_all < st.near_mm)           # row-major: by sample, then pair
    i, j = pairs[p, 0], pairs[p, 1]
    dist, dr_i, dr_j = capsule_distance_gradient(sub, qq[h, pl[p, 0]], qq[h, pl[p, 1]],
                                                 pl[p, 0], pl[p, 1])
    matrix, const, kept = _linearised(q, h, [(i, dr_i), (j, dr_j)], dist, local, pos.n, n_var)
    lo = pos.buffer[i[kept]] + pos.buffer[j[kept]] + need[p[kept]] - const[kept]
    return matrix, lo, worst


def solve_group(p_all: sp.csc_matrix, lin: np.ndarray, a_mat: sp.csc_matrix, lo: np.ndarray,
                hi: np.ndarray, x0: np.ndarray, eps: float, max_iter: int = 20000
               ) -> tuple[np.ndarray | None, str]:
    """OSQP on one QP, warm-started at x0: the solution (None unless solved and
    finite within ``max_iter`` iterations) and the status."""
    x, _, status = solve_with_duals(p_all, lin, a_mat, lo, hi, x0, None, eps, max_iter)
    return x, status


def solve_with_duals(p_all: sp.csc_matrix, lin: np.ndarray, a_mat: sp.csc_matrix,
                     lo: np.ndarray, hi: np.ndarray, x0: np.ndarray, y0: np.ndarray | None,
                     eps: float, max_iter: int = 20000
                     ) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """:func:`solve_group`, warm-started at duals ``y0`` too (one per row of
    ``a_mat``) if given, also returning the duals (None where it failed)."""
    solver = osqp.OSQP()
    solver.setup(P=p_all, q=lin, A=a_mat, l=lo, u=hi, eps_abs=eps, eps_rel=eps,
                 max_iter=max_iter, polishing=True, verbose=False)
    if y0 is None:
        solver.warm_start(x=x0)
    else:
        solver.warm_start(x=x0, y=y0)
    res = solver.solve(raise_error=False)
    status = str(res.info.status).lower()
    if "solved" not in status or "unsolved" in status or res.x is None \
            or not np.all(np.isfinite(res.x)):
        return None, None, status
    return res.x, res.y, status
