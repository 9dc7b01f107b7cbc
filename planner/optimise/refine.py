"""Refinement: sequential convex programming (OSQP) over knots in time.

The whole field shares one grid of K knots in normalised time. A group of
positioners is optimised with everyone else fixed as moving obstacles:

    minimise   sum_k |x_(k+1) - 2 x_k + x_(k-1)|^2  +  w |x - x_warm|^2
    subject to x_0 = start, x_(K-1) = goal, joint ranges, |x_k - x_cur| <= rho,
               |x_(k+1) - x_k| <= step_max,
               r(x_cur) + dr . (x - x_cur) >= buffers + margin   at knots and
               midpoints, for every pair near contact (linearised capsule distance)

solved again around each new iterate until the true clearances (checked at knots
and midpoints) hold. Time comes afterwards from one common time per knot for the
whole field (:func:`knot_times`), which keeps the configuration path, so what was
collision-free as a path stays collision-free in time. :func:`refine_windows`
refines only time windows around a trajectory's collisions; :mod:`planner.speedup`
then takes back what the retiming would otherwise stretch (joint steps beyond
the grid's, second differences beyond the acceleration limits), by SCP with the
same QP on the positioners concerned.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from ..model.errors import SettingsError
from ..model.geometry import capsule_distance_gradient, forward_kinematics, pair_clearance
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners
from ..workers import Workers

log = logging.getLogger(__name__)


#: Linear penalty (per mm of violated linearised clearance) of the slack variables.
#: Tried, not kept: a proximal term mu |x - x_cur|^2 in the QPs of the hasty
#: widened groups. It cuts OSQP's iterations 2-9x (the smoothness Hessian is
#: ill-conditioned), SDSS-V 500 seed 11 21 -> 11 s and seed 5 28 -> 16 s, but
#: it keeps the displacement local where crossed arms need a broad one: at mu
#: 1 and 0.1 moons-1000-s1 1.103x -> 1.17-1.18x and nextgen-500-s2 16.7 -> 32.5
#: s (1.205x -> 1.227x); at 0.01 nextgen-500-s2 still 16.7 -> 30.2 s. On every
#: group, seed 1 failed its 1x try. Also tried: a signed distance for crossed
#: arms (minus the least distance from an end of one to the other, with its
#: gradient) in the linearisation: seed 1's groups all stayed crossed (384 s,
#: incomplete); the direction between the bases at r = 0 works better.
SLACK_PENALTY = 1e3
#: In a hasty window refinement (:func:`refine_windows`), a group that may still be
#: widened gives up after STALL_PATIENCE QPs in a row
#: that raise its worst clearance by less than STALL_GAIN_MM, once that is within
#: STALL_DEPTH_MM of contact (sdss5-0500: a pair stuck near -0.5 mm for 25 QPs,
#: cleared by its widened group in 2). Deeper, crossed arms often sit at full
#: overlap for 10 QPs before they come apart (moons-1000-s1), so they keep going.
STALL_PATIENCE, STALL_GAIN_MM, STALL_DEPTH_MM = 6, 0.01, 1.0
#: A widened group gives up as a narrow one does, and also when it is still deeper
#: than STALL_DEPTH_MM after WIDE_DEEP_PATIENCE QPs, unless no wider window comes
#: after (the last round): widened groups that came apart
#: did so within 14 QPs on sdss5-500-s1 and moons-1000-s1, and one QP on 25
#: positioners takes ~0.5 s. (Narrow groups keep going: on moons-1000-s1 they
#: came apart after up to 17 QPs, and giving up at 12 cost the field 1.35x -> 1.9x.)
WIDE_DEEP_PATIENCE = 16
#: In a hasty window refinement, a narrow group that may still be widened gives up
#: when it is still deeper than STALL_DEPTH_MM after NARROW_DEEP_PATIENCE QPs: on
#: sdss5-2500-s1 its widened group then gets clear at the grid's speed (1.27x the
#: bound instead of 1.66x after the 2x try); moons-1000-s1 needs more than 20.
NARROW_DEEP_PATIENCE = 25


@dataclass(frozen=True)
class RefineSettings:
    """margin_mm: clearance demanded beyond the buffers; near_mm: pairs closer than
    this (clearance) are constrained; trust_deg: per-iteration trust region;
    step_max_deg: joint motion allowed between knots; iterations per group."""

    margin_mm: float = 0.2
    near_mm: float = 3.0
    trust_deg: float = 15.0
    step_max_deg: float = 12.0
    iterations: int = 30
    warm_weight: float = 1e-3
    eps: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("margin_mm", "near_mm", "trust_deg", "step_max_deg", "eps"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")


@dataclass(frozen=True)
class RefineResult:
    """q (K, N, 2) deg: the refined field trajectory; ok: every group converged;
    groups: sizes; iterations: QPs solved; min_clearance_mm at knots/midpoints;
    clearance (2K - 1, P) mm of every neighbour pair there (see :func:`clearances`);
    widened: groups refined again with their neighbours."""

    q: np.ndarray
    ok: bool
    groups: tuple[int, ...]
    iterations: int
    min_clearance_mm: float
    wall_time_s: float
    clearance: np.ndarray | None = None
    widened: int = 0


#: Clearances (mm) above which :func:`clearances` may give a lower bound instead
#: of the exact value (refinement raises it to its near_mm and twice its margin
#: when they are larger).
EXACT_BELOW_MM = 5.0


#: Samples x pairs (or positioners) per chunk of :func:`clearances` (its temporary
#: arrays stay at tens of MB however large the field and the trajectory).
CHUNK_ELEMENTS = 1 << 19


def clearances(pos: Positioners, q: np.ndarray, pairs: np.ndarray,
               exact_below: float = EXACT_BELOW_MM) -> np.ndarray:
    """(2K - 1, P) capsule clearances at the knots and the midpoints between them:
    exact below ``exact_below`` mm, elsewhere a lower bound of at least that.
    Computed in chunks of samples, for the positioners of ``pairs`` only."""
    rows, local = np.unique(pairs, return_inverse=True)
    local = local.reshape(pairs.shape)
    sub = pos.subset(rows)
    n_h = 2 * len(q) - 1
    out = np.empty((n_h, len(pairs)))
    chunk = max(1, CHUNK_ELEMENTS // max(len(pairs), len(rows), 1))
    for h0 in range(0, n_h, chunk):
        h = np.arange(h0, min(n_h, h0 + chunk))
        elbow, tip = forward_kinematics(sub, _sample_poses(q, h, rows))
        out[h0:h0 + len(h)] = pair_clearance(sub, elbow, tip, local, exact_below=exact_below)
    return out


def _sample_poses(q: np.ndarray, h: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(H, R, 2) deg: the poses of ``rows`` at samples h of q (K, N, 2): h = 2k is
    knot k, h = 2k + 1 the midpoint after it (0.5 (a + a) == a exactly)."""
    cols = rows[None, :]     # (index both axes at once: no copy of every row)
    return 0.5 * (q[(h // 2)[:, None], cols] + q[((h + 1) // 2)[:, None], cols])


def exact_rows_below(st: RefineSettings) -> float:
    return max(EXACT_BELOW_MM, st.near_mm, 2.0 * st.margin_mm)


def window_groups(bad_pairs: np.ndarray, n: int) -> list[np.ndarray]:
    """Connected components of the positioners in trouble, through the pairs
    (B, 2) that are in trouble together."""
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in bad_pairs:
        parent[find(int(a))] = find(int(b))
    roots: dict[int, list[int]] = {}
    for r in np.unique(bad_pairs):
        roots.setdefault(find(int(r)), []).append(int(r))
    return [np.array(v) for v in roots.values()]


def needed_clearance(pos: Positioners, q: np.ndarray, pairs: np.ndarray,
                     margin: float) -> np.ndarray:
    """(P,) mm: the clearance demanded of each pair, the margin or less where a
    fixed end (first or last knot) is closer than that."""
    ends = clearances(pos, q[[0, -1]], pairs, max(EXACT_BELOW_MM, 2.0 * margin))[[0, 2]]
    return np.clip(ends.min(axis=0), 0.0, margin)


def refine(pos: Positioners, graph: NeighbourGraph, q_warm: np.ndarray,
           settings: RefineSettings | None = None,
           step_max: np.ndarray | None = None, hold: int = 1,
           clear: np.ndarray | None = None, widen: int = 0,
           workers: Workers | None = None, patient: bool = True,
           widen_deep: bool = True) -> RefineResult:
    """Remove the collisions of the field trajectory q_warm (K, N, 2) deg (its
    first and last knots are kept) by SCP on each group of colliding positioners.
    ``step_max`` (N, 2) deg, if given, replaces the settings' step bound per
    joint (v_max h). ``hold`` knots at each end are kept (2: the second
    differences at the ends stay as they were, for a window cut out of a longer
    trajectory). ``clear``: the clearances of q_warm (:func:`clearances`), if
    known; afterwards only the pairs of the groups refined are measured again.
    Up to ``widen`` groups that stay in collision are refined again together
    with their neighbours (all free to move), but unless ``widen_deep`` not those
    still deeper than STALL_DEPTH_MM in collision; unless ``patient``, groups
    give up early where they stall (see STALL_PATIENCE). With ``workers``, the groups are
    refined side by side, each against the others as they were (the clearances
    measured afterwards judge the whole)."""
    t0 = time.perf_counter()
    st = settings or RefineSettings()
    q = q_warm.copy()
    pairs = graph.pairs
    cut = exact_rows_below(st)
    clear = clearances(pos, q, pairs, cut) if clear is None else clear.copy()
    bad = pairs[(clear < 0.5 * needed_clearance(pos, q, pairs, st.margin_mm)).any(axis=0)]
    groups = window_groups(bad, pos.n)
    if workers is not None and workers.parallel(len(groups)):
        futures = [workers.submit(refine_group, pos, graph, q, group, st, step_max, hold,
                                  k < widen, patient, widen_deep)
                   for k, group in enumerate(groups)]
        outcomes = [f.result() for f in futures]
        for out in outcomes:
            q[:, out.group] = out.q
    else:
        outcomes = []
        for group in groups:    # one after another, each against those refined before
            used = sum(out.widened for out in outcomes)
            outcomes.append(refine_group(pos, graph, q, group, st, step_max, hold, used < widen,
                                        patient, widen_deep))
            q[:, outcomes[-1].group] = outcomes[-1].q
    moved = np.zeros(pos.n, dtype=bool)
    for out in outcomes:
        moved[out.group] = True
    again = np.flatnonzero(moved[pairs[:, 0]] | moved[pairs[:, 1]])
    if again.size:
        clear[:, again] = clearances(pos, q, pairs[again], cut)
    ok = all(out.ok for out in outcomes) and bool(clear.min(initial=np.inf) >= 0)
    return RefineResult(q, ok, tuple(out.size for out in outcomes),
                        sum(out.iterations for out in outcomes),
                        float(clear.min(initial=np.inf)), time.perf_counter() - t0, clear,
                        sum(out.widened for out in outcomes))


@dataclass(frozen=True)
class _GroupOutcome:
    """One group's refinement: its rows (the widened group where that won), their
    knots q (K, G, 2) deg, whether it got clear, QPs, size tried last, widened."""

    group: np.ndarray
    q: np.ndarray
    ok: bool
    iterations: int
    size: int
    widened: bool


def refine_group(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                st: RefineSettings, step_max: np.ndarray | None, hold: int,
                can_widen: bool, patient: bool, widen_deep: bool = True) -> _GroupOutcome:
    """SCP on ``group``; if it stays in collision and ``can_widen``, again on the
    group with its neighbours, all free; unless ``patient``, both give up where
    they stall (runs in a worker process, too)."""
    q_new, its, good, worst = _refine_group(pos, graph, q, group, st, step_max, hold,
                                            *((None, None) if patient or not can_widen
                                              else (STALL_PATIENCE, NARROW_DEEP_PATIENCE)))
    # A narrow group still deeper than STALL_DEPTH_MM wants a longer window more
    # than more positioners; unless ``widen_deep`` it is not widened.
    deep = not widen_deep and worst < -STALL_DEPTH_MM
    size, widened = len(group), not good and can_widen and not deep
    if widened:
        wider = graph.with_neighbours(group)
        q_wide, its_wide, good, _ = _refine_group(
            pos, graph, q, wider, st, step_max, hold,
            *((None, None) if patient else (STALL_PATIENCE, WIDE_DEEP_PATIENCE)))
        its, size = its + its_wide, len(wider)
        if good:
            q_new, group = q_wide, wider
    return _GroupOutcome(group, q_new[:, group], good, its, size, widened)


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


def group_setup(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                 st: RefineSettings) -> Group:
    g, interior = len(group), q.shape[0] - 2
    in_group = np.zeros(pos.n, dtype=bool)
    in_group[group] = True
    pairs = graph.pairs[in_group[graph.pairs[:, 0]] | in_group[graph.pairs[:, 1]]]
    p_mat, c_base = _smoothness(q.shape[0], g, q[:, group], st.warm_weight)
    rng = pos.joint_range[group]                                      # (g, 2, 2)
    return Group({int(r): a for a, r in enumerate(group)}, in_group, pairs,
                  needed_clearance(pos, q, pairs, st.margin_mm), interior * g * 2, p_mat, c_base,
                  q[1:-1, group].reshape(-1), rng, np.tile(rng[:, :, 0].reshape(-1), interior),
                  np.tile(rng[:, :, 1].reshape(-1), interior))


def _refine_group(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, group: np.ndarray,
                  st: RefineSettings, step_max: np.ndarray | None = None, hold: int = 1,
                  patience: int | None = None, deep_patience: int | None = None
                  ) -> tuple[np.ndarray, int, bool, float]:
    """SCP on ``group`` (the others fixed): the refined q, the QPs solved,
    whether every clearance holds, and the worst clearance (mm) of the group's
    pairs in the q returned. ``patience``: give up after that many QPs in a
    row that do not raise the worst clearance by STALL_GAIN_MM (once within
    STALL_DEPTH_MM of contact); ``deep_patience``: give up after that many QPs
    if it is still deeper than that."""
    k_count = q.shape[0]
    g = len(group)
    interior = k_count - 2
    su = group_setup(pos, graph, q, group, st)
    local, pairs, need, n_var = su.local, su.pairs, su.need, su.n_var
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
        c_rows, c_lo, worst = clearance_rows(pos, q, pairs, need, local, st, n_var)
        if worst > best_worst + STALL_GAIN_MM or best_worst < -STALL_DEPTH_MM:
            gained = it - 1
        if worst > best_worst:
            best_q, best_worst = q, worst
        if c_rows is None:
            return q, it - 1, True, worst
        if deep_patience is not None and best_worst < -STALL_DEPTH_MM \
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
                              np.full(n_c, SLACK_PENALTY)])
        x, status = solve_group(p_all, lin, a_mat, lo, hi, np.concatenate([x_cur, np.zeros(n_c)]),
                           st.eps)
        if x is None:
            log.debug("group of %d: QP %d ended with status %r", g, it, status)
            return best_q, it, best_worst >= 0, best_worst
        q = q.copy()
        # OSQP meets bounds only to its tolerance: clip into the joint ranges.
        q[1:-1, group] = np.clip(x[:n_var].reshape(interior, g, 2),
                                 rng[None, :, :, 0], rng[None, :, :, 1])
    rows, _, worst = clearance_rows(pos, q, pairs, need, local, st, n_var)
    if rows is None:
        return q, st.iterations, True, worst
    if worst > best_worst:
        best_q, best_worst = q, worst
    return best_q, st.iterations, best_worst >= 0, best_worst


def _smoothness(k_count: int, g: int, qg: np.ndarray, w: float) -> tuple[sp.csc_matrix, np.ndarray]:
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
    rows_used, pl = np.unique(pairs, return_inverse=True)
    pl = pl.reshape(pairs.shape)
    sub = pos.subset(rows_used)
    qq = _sample_poses(q, np.arange(2 * k_count - 1), rows_used)
    elbow, tip = forward_kinematics(sub, qq)
    clear_all = pair_clearance(sub, elbow, tip, pl, exact_below=st.near_mm)
    worst = float(clear_all.min(initial=np.inf))
    if not always and float((clear_all - 0.5 * need).min(initial=np.inf)) >= 0:
        return None, None, worst
    h, p = np.nonzero(clear_all < st.near_mm)           # row-major: by sample, then pair
    i, j = pairs[p, 0], pairs[p, 1]
    dist, dr_i, dr_j = capsule_distance_gradient(sub, qq[h, pl[p, 0]], qq[h, pl[p, 1]],
                                                 pl[p, 0], pl[p, 1])
    k, mid = h // 2, (h % 2).astype(bool)
    g = len(local)
    member = np.full(pos.n, -1)
    member[list(local)] = list(local.values())
    const = dist.copy()
    cols, vals, owner = [], [], []
    w = np.where(mid, 0.5, 1.0)
    for row, grad in ((i, dr_i), (j, dr_j)):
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
    lo = pos.buffer[i[kept]] + pos.buffer[j[kept]] + need[p[kept]] - const[kept]
    return (sp.csc_matrix((np.concatenate(vals), (row_of, np.concatenate(cols))),
                          shape=(len(kept), n_var)), lo, worst)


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


def knot_times(pos: Positioners, q: np.ndarray, margin: float = 0.995,
               rounds: int = 1000, h0: np.ndarray | None = None) -> np.ndarray:
    """Knot times (K,) s, from 0, for the grid q (K, N, 2) deg shared by every
    positioner (a common reparameterisation keeps the configuration path), as
    short as the joints' velocity limits and the spec's finite-difference
    acceleration limits (x margin) allow: each interval starts velocity-limited;
    the two intervals next to a knot whose acceleration is too high are stretched
    by the square root of the excess, until none is (intervals only grow, so
    velocities only fall). ``h0`` (K-1,) s, if given, are the shortest intervals
    allowed (a grid's own spacing: only where it breaks a limit is time added)."""
    vlim, alim = pos.vmax * margin, pos.amax * margin
    dq = np.diff(q, axis=0)                                            # (K-1, N, 2)
    h = np.maximum(np.max(np.abs(dq) / vlim, axis=(1, 2), initial=0.0), 1e-3)
    if h0 is not None:
        h = np.maximum(h, h0)
    for _ in range(rounds):
        v = dq / h[:, None, None]
        a = (v[1:] - v[:-1]) / ((h[1:] + h[:-1]) / 2)[:, None, None]    # (K-2, N, 2)
        ratio = np.max(np.abs(a) / alim, axis=(1, 2), initial=0.0)
        if not np.any(ratio > 1.0):
            break
        grow = np.ones_like(h)
        f = np.where(ratio > 1.0, np.sqrt(ratio) * (1.0 + 1e-3), 1.0)
        np.maximum.at(grow, np.arange(len(ratio)), f)
        np.maximum.at(grow, np.arange(1, len(ratio) + 1), f)
        h *= grow
    else:
        raise RuntimeError("knot_times did not converge")  # cannot happen: h only grows
    return np.concatenate([[0.0], np.cumsum(h)])


#: Groups widened to their neighbours per window refinement, at most (a field that
#: the schedule left in many knots does not get clear this way, and wide QPs are slow).
WIDEN_BUDGET = 8


def refine_windows(pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
                   settings: RefineSettings | None = None, pad: int = 20,
                   step_max: np.ndarray | None = None, rounds: int = 3,
                   widen: int = WIDEN_BUDGET, workers: Workers | None = None,
                   hasty: bool = False, clear: np.ndarray | None = None,
                   patient_last: bool = True) -> RefineResult:
    """Refine a field trajectory q (K, N, 2) deg only around its collisions: each
    run of knots where capsules overlap, widened by ``pad`` knots each side (runs
    that then touch are merged), is refined with the two knots bounding it at
    each end held. Collisions left are tried again, up to ``rounds`` times, in
    windows twice as wide each time. Up to ``widen`` groups in all that stay in
    collision are refined again with their neighbours free (see :func:`refine`).
    ``workers`` refine the windows side by side (their budgets of widened groups
    split evenly), or the groups of a lone window. Each window's problem holds
    only the positioners in collision in it and WINDOW_HOPS of neighbours (see
    :func:`_window_cut`), so its size does not grow with the field's.
    ``hasty``: in all rounds but the last, groups give up where they stall (see
    STALL_PATIENCE), for a first
    try that a more patient one backs up; and in the rounds between the first
    and the last, groups still deep in collision are not widened (their wider
    window comes next: on sdss5-500-s1 the widened groups of the first two
    rounds all failed after 16 QPs each, about 25 s a round, and those of the
    last got clear in 5-10; widening in the first round is what clears
    moons-500-s1 at 1x); with ``hasty`` and not ``patient_last``, the last round
    too. ``clear``: the clearances of q (:func:`clearances` with
    the settings' cut), where known (a try that goes on from the last one's
    ``RefineResult.clearance``: on a field of 10,000, 7 s)."""
    t0 = time.perf_counter()
    st = settings or RefineSettings()
    q = q.copy()
    sizes: list[int] = []
    iterations = 0
    clear = (clearances(pos, q, graph.pairs, exact_rows_below(st)) if clear is None
             else clear.copy())                                    # kept up to date
    for round_ in range(rounds):
        windows = _windows(clear, len(q), pad)
        if not windows:
            break
        # Windows share no knot but their held ends: each is its own problem, on
        # the positioners around its collisions only.
        cuts = [_window_cut(pos, graph, q, clear, lo, hi, step_max) for lo, hi in windows]
        args = [cut.args(st) for cut in cuts]
        patient = not hasty or (patient_last and round_ == rounds - 1)   # no wider window
        widen_deep = patient or round_ == 0
        if workers is not None and workers.parallel(len(windows)):
            shares = np.diff(np.linspace(0, widen, len(windows) + 1).round()).astype(int)
            parts = [f.result() for f in [workers.submit(refine, *a, int(share), None, patient,
                                                         widen_deep)
                                           for a, share in zip(args, shares, strict=True)]]
        else:
            parts = []
            for a in args:
                parts.append(refine(*a, widen - sum(p.widened for p in parts), workers, patient,
                                    widen_deep))
        for (lo, hi), cut, part in zip(windows, cuts, parts, strict=True):
            widen -= part.widened
            q[lo:hi + 1, cut.rows] = part.q
            clear[2 * lo:2 * hi + 1, cut.pair_index] = cut.measured(part.clearance)
            sizes.extend(part.groups)
            iterations += part.iterations
        pad *= 2
    final = float(clear.min(initial=np.inf))
    return RefineResult(q, final >= 0, tuple(sizes), iterations, final,
                        time.perf_counter() - t0, clear)


#: Neighbour hops around the positioners in collision in a window that its
#: problem holds: groups form from pairs that involve those positioners (one hop),
#: a widened group takes its neighbours (two), whose neighbours it is checked
#: against (three).
WINDOW_HOPS = 3


@dataclass(frozen=True)
class _WindowCut:
    """One window's problem: the field's rows (R,) it holds, their knots q (K, R, 2)
    deg, its graph and the index into the field's pairs of each of its pairs,
    their clearances as measured, seen (2K - 1, P) mm, and as :func:`refine` gets
    them, clear (infinite where a pair does not involve a positioner in
    collision: those are no group's seed), step_max (R, 2) or None."""

    pos: Positioners
    graph: NeighbourGraph
    rows: np.ndarray
    pair_index: np.ndarray
    q: np.ndarray
    clear: np.ndarray
    seen: np.ndarray
    step_max: np.ndarray | None

    def args(self, st: RefineSettings) -> tuple:
        """The arguments of :func:`refine` up to ``clear``."""
        return (self.pos, self.graph, self.q, st, self.step_max, 2, self.clear)

    def measured(self, clear: np.ndarray) -> np.ndarray:
        """The clearances (2K - 1, P) of the window's pairs after :func:`refine`:
        those it did not measure again are as they were."""
        return np.where(np.isinf(clear), self.seen, clear)


def _window_cut(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, clear: np.ndarray,
                lo: int, hi: int, step_max: np.ndarray | None) -> _WindowCut:
    """The problem of the window of knots lo..hi (see :class:`_WindowCut`): the
    positioners in collision there and WINDOW_HOPS of neighbours, so that its
    size does not grow with the field's."""
    seen = clear[2 * lo:2 * hi + 1]
    crossed = np.zeros(pos.n, dtype=bool)
    crossed[graph.pairs[(seen < 0).any(axis=0)]] = True
    rows = np.flatnonzero(crossed)
    for _ in range(WINDOW_HOPS):
        rows = graph.with_neighbours(rows)
    sub, pair_index = graph.subgraph(rows)
    seen = seen[:, pair_index]
    seeds = crossed[graph.pairs[pair_index]].any(axis=1)
    return _WindowCut(pos.subset(rows), sub, rows, pair_index, q[lo:hi + 1, rows],
                      np.where(seeds[None], seen, np.inf), seen,
                      None if step_max is None else np.asarray(step_max, float)[rows])


def _windows(clear: np.ndarray, k_count: int, pad: int) -> list[list[int]]:
    """Knot ranges [lo, hi] around the collisions in clearances (2K - 1, P)."""
    bad = np.flatnonzero((clear < 0).any(axis=1)) // 2
    windows: list[list[int]] = []
    for k in np.unique(bad):
        lo, hi = max(0, int(k) - pad - 1), min(k_count - 1, int(k) + 2 + pad)
        if windows and lo <= windows[-1][1]:
            windows[-1][1] = hi
        else:
            windows.append([lo, hi])
    return windows
