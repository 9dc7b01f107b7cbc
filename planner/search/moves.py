"""The local search's state (every positioner's pick and its conflicts) and its
moves: the prioritised first pass, min-conflicts moves, pair and cluster moves."""
from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..model.geometry import (
    fiducial_clearance,
    forward_kinematics,
    pair_clearance,
    point_segment_distance,
    segment_distance,
)
from ..model.kernels import closer_any, closer_rows
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners
from .families import LINE, Motions, Profiles, motions, trajectories
from .settings import ScheduleResult, ScheduleSettings, SearchState

#: Where a search's obstacles stand while they do not count (mm).
FAR_MM = 1e6


@dataclass(frozen=True)
class SearchField:
    """What the search checks against: pairs (P, 2) with their required clearance
    need (P,); the graph's CSR over positioners (neighbour rows) with each entry's
    pair index; fiducials."""

    pos: Positioners
    pairs: np.ndarray
    need: np.ndarray
    indptr: np.ndarray
    other: np.ndarray
    pair_id: np.ndarray
    fiducials: Fiducials
    fid_pairs: np.ndarray
    fid_need: np.ndarray
    settings: ScheduleSettings

    def neighbours(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        sl = slice(self.indptr[i], self.indptr[i + 1])
        return self.other[sl], self.pair_id[sl]

    def fiducials_of(self, i: int) -> np.ndarray:
        """Rows of ``fid_pairs`` that involve positioner row i."""
        return np.flatnonzero(self.fid_pairs[:, 0] == i) if len(self.fid_pairs) \
            else np.zeros(0, dtype=np.int64)


def search_field(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, start: np.ndarray,
                 goal: np.ndarray, settings: ScheduleSettings) -> SearchField:
    """The field as the search sees it, its clearances asked of ``settings.margin_mm``
    (or less, where a pair starts or ends closer)."""
    margin = settings.margin_mm
    pairs = graph.pairs
    ends = [forward_kinematics(pos, q) for q in (start, goal)]
    need = np.minimum.reduce([np.full(len(pairs), margin)]
                             + [pair_clearance(pos, e, t, pairs) for e, t in ends]) - 1e-9
    fid = graph.fiducial_pairs
    fid_need = np.full(len(fid), margin)
    if len(fid):
        for e, t in ends:
            fid_need = np.minimum(fid_need, fiducial_clearance(pos, e, t, fiducials.xy,
                                                               fiducials.radius, fid))
        fid_need -= 1e-9
    # graph.pairs are sorted (i < j): each CSR entry (row, other) finds its pair.
    rows = np.repeat(np.arange(pos.n), np.diff(graph.indptr))
    lo, hi = np.minimum(rows, graph.indices), np.maximum(rows, graph.indices)
    pid = np.searchsorted(pairs[:, 0] * pos.n + pairs[:, 1], lo * pos.n + hi)
    return SearchField(pos, pairs, need, graph.indptr, graph.indices, pid, fiducials, fid,
                       fid_need, settings)


def pair_conflicts(fld: SearchField, elbow: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """(P,) bool: pairs closer than their need at some sample."""
    out = np.zeros(len(fld.pairs), dtype=bool)
    for t0 in range(0, len(elbow), 32):
        c = pair_clearance(fld.pos, elbow[t0:t0 + 32], tip[t0:t0 + 32], fld.pairs)
        out |= (c < fld.need).any(axis=0)
    return out


def candidate_conflicts(fld: SearchField, st: SearchState, i: int, elbow: np.ndarray,
                        tip: np.ndarray, nb: np.ndarray, pid: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Conflicts of candidate arms elbow, tip (K, T, 2) of row i: with each
    neighbour (K, m) bool, and fiducial conflicts (K,) int."""
    pos = fld.pos
    hit = closer_rows(elbow, tip, st.elbow, st.tip, nb, 0.5 * (pos.l_beta[i] + pos.l_beta[nb]),
                      fld.need[pid] + pos.buffer[i] + pos.buffer[nb])
    fid_hits = np.zeros(len(elbow), dtype=np.int64)
    for p in fld.fiducials_of(i):
        f = fld.fid_pairs[p, 1]
        d = point_segment_distance(fld.fiducials.xy[f], elbow, tip)
        fid_hits += (d - pos.buffer[i] - fld.fiducials.radius[f] < fld.fid_need[p]).any(axis=1)
    return hit, fid_hits


def pair_and_cluster_moves(fld: SearchField, prof: Profiles, state: SearchState, start: np.ndarray,
                           deadline: int, settings: ScheduleSettings, rng: np.random.Generator
                          ) -> int:
    """A pair move (else a cluster move) for every pair in conflict; returns the count."""
    moves = 0
    for a, b in rng.permutation(fld.pairs[state.conflict]):
        if state.conflict[pair_index(fld, int(a), int(b))]:
            if not pair_move(fld, prof, state, int(a), int(b), start, deadline, settings, rng):
                cluster_move(fld, prof, state, int(a), int(b), start, deadline, settings, rng)
            moves += 1
    return moves


def single_moves(fld: SearchField, prof: Profiles, state: SearchState, start: np.ndarray,
                 deadline: int, settings: ScheduleSettings, rng: np.random.Generator) -> int:
    """Min-conflicts moves of random positioners in conflict, ``sweeps`` per
    positioner in conflict at the start; returns the count."""
    budget = settings.sweeps * int((state.count > 0).sum())
    for move in range(budget):
        conflicted = np.flatnonzero(state.count > 0)
        if not len(conflicted):
            return move
        i = int(conflicted[rng.integers(len(conflicted))])
        nb, pid = fld.neighbours(i)
        pick = pick_motion(fld, prof, state, i, start, deadline, nb, pid, settings, rng,
                     settings.noise)
        if pick is not None:
            apply_pick(state, i, pick, nb, pid)
    return budget


def initial_state(pos: Positioners, fld: SearchField, prof: Profiles, start: np.ndarray,
                  goal: np.ndarray, t_count: int) -> SearchState:
    if prof.s is None:
        raise ValueError("initial_state needs the profiles sampled for the whole field")
    idx = np.minimum(np.arange(t_count), prof.s.shape[2] - 1)
    q = start[None] + prof.s[LINE][:, idx].T[..., None] * prof.delta[LINE][None]
    q = np.clip(q, pos.joint_range[None, :, :, 0], pos.joint_range[None, :, :, 1])
    elbow, tip = forward_kinematics(pos, q)
    conflict = pair_conflicts(fld, elbow, tip)
    fid = np.zeros(pos.n, dtype=np.int64)
    if len(fld.fid_pairs):
        c = fiducial_clearance(pos, elbow, tip, fld.fiducials.xy, fld.fiducials.radius,
                               fld.fid_pairs)                            # (T, F)
        np.add.at(fid, fld.fid_pairs[:, 0], (c < fld.fid_need).any(axis=0).astype(np.int64))
    count = fid + np.bincount(fld.pairs[conflict].ravel(), minlength=pos.n)
    return SearchState(q, elbow, tip, conflict, fid, count, np.zeros(pos.n, dtype=np.int64),
                  prof.duration[LINE].copy())


@dataclass(frozen=True)
class Pick:
    """One positioner's chosen motion: arms (T, 2) sampled, its conflicts with
    neighbours (m,) bool and fiducials, family and exact end time."""

    q: np.ndarray
    elbow: np.ndarray
    tip: np.ndarray
    hit: np.ndarray
    fid: int
    family: int
    end_s: float


def evaluate_motions(fld: SearchField, prof: Profiles, state: SearchState, i: int,
                     start: np.ndarray, m: Motions, nb: np.ndarray, pid: np.ndarray):
    """Samples (K, T, 2) of row i's motions ``m``, their arms, and their conflicts
    with neighbours ``nb`` (K, m) and with fiducials (K,)."""
    pos = fld.pos
    q, elbow, tip = trajectories(prof, pos, i, start[i], m, len(state.q))
    hit, fid = candidate_conflicts(fld, state, i, elbow, tip, nb, pid)
    return q, elbow, tip, hit, fid


def take_motions(m: Motions, idx: np.ndarray) -> Motions:
    return Motions(m.kind[idx], m.start[idx], m.finish[idx], m.family[idx])


def pick_motion(fld: SearchField, prof: Profiles, state: SearchState, i: int, start: np.ndarray,
                deadline: int, nb: np.ndarray, pid: np.ndarray, settings: ScheduleSettings,
                rng: np.random.Generator, noise: float) -> Pick | None:
    """Row i's least-conflicting motion against neighbours ``nb`` as they are now
    (ties: earliest finish, then at random; with chance ``noise`` a random one
    no worse than its current conflicts). The ``first_look`` earliest-finishing
    motions are looked at first: if one is free of conflicts, so is the answer."""
    every = motions(prof, i, deadline, settings)
    if not len(every.kind):
        return None
    noisy = rng.random() < noise
    order = np.argsort(every.finish, kind="stable")
    for idx in ([order] if noisy or len(order) <= fld.settings.first_look
                else [order[:fld.settings.first_look], order]):
        m = take_motions(every, idx)
        q, elbow, tip, hit, fid = evaluate_motions(fld, prof, state, i, start, m, nb, pid)
        conflicts = hit.sum(axis=1) + fld.settings.fiducial_weight * fid
        if conflicts.min() == 0 or len(idx) == len(order):
            break
    cost = conflicts + 1e-3 * m.finish / max(deadline, 1)
    pool = np.flatnonzero(conflicts <= state.count[i]) if noisy else np.zeros(0, np.int64)
    if len(pool):
        best = int(pool[rng.integers(len(pool))])
    else:
        ties = np.flatnonzero(cost <= cost.min() + 1e-12)
        best = int(ties[rng.integers(len(ties))])
    return pick_of(prof, m, best, i, q, elbow, tip, hit[best], fid[best])


def pick_of(prof: Profiles, m: Motions, k: int, i: int, q: np.ndarray, elbow: np.ndarray,
            tip: np.ndarray, hit: np.ndarray, fid: int) -> Pick:
    """Motion k of row i's candidates (samples q, elbow, tip (K, T, 2)) as a pick
    with its conflicts ``hit`` (m,) and ``fid``."""
    used = m.kind[k] >= 0
    end_s = float(np.max(m.start[k][used] * prof.dt_s + prof.duration[m.kind[k][used], i],
                         initial=0.0))
    return Pick(q[k], elbow[k], tip[k], hit, int(fid), int(m.family[k]), end_s)


def apply_pick(state: SearchState, i: int, pick: Pick, nb: np.ndarray, pid: np.ndarray) -> None:
    """Make ``pick`` row i's motion and update the conflict counts."""
    state.q[:, i], state.elbow[:, i], state.tip[:, i] = pick.q, pick.elbow, pick.tip
    state.family[i], state.end_s[i] = pick.family, pick.end_s
    set_conflicts(state, i, pick.hit, pick.fid, nb, pid)


def set_conflicts(state: SearchState, i: int, hit: np.ndarray, fid: int, nb: np.ndarray,
                  pid: np.ndarray) -> None:
    """Row i's conflicts with neighbours ``nb`` (pairs ``pid``) are now ``hit``
    (m,) bool, and ``fid`` with fiducials: update pairs and counts."""
    old = state.conflict[pid]
    state.conflict[pid] = hit
    np.add.at(state.count, nb, hit.astype(np.int64) - old.astype(np.int64))
    state.fid[i] = fid
    state.count[i] = int(hit.sum()) + fid


def candidate_motions(fld: SearchField, prof: Profiles, state: SearchState, i: int,
                      start: np.ndarray, deadline: int, settings: ScheduleSettings, skip: int
                     ) -> tuple[Motions, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row i's motions, their samples (K, T, 2), arms, and their conflicts (K,)
    with every neighbour but row ``skip`` and with fiducials."""
    m = motions(prof, i, deadline, settings)
    nb, pid = fld.neighbours(i)
    keep = nb != skip
    q, elbow, tip, hit, fid = evaluate_motions(fld, prof, state, i, start, m, nb[keep], pid[keep])
    return m, q, elbow, tip, hit.sum(axis=1) + fld.settings.fiducial_weight * fid


def pair_move(fld: SearchField, prof: Profiles, state: SearchState, a: int, b: int,
              start: np.ndarray, deadline: int, settings: ScheduleSettings,
              rng: np.random.Generator) -> bool:
    """Re-pick rows a and b together (the others as they are): the combination
    with the fewest conflicts in all (ties: earliest finish, then at random),
    among each side's motions within one conflict of its best against the
    others. Returns whether the pair's conflict went away."""
    sides = [candidate_motions(fld, prof, state, i, start, deadline, settings, j)
             for i, j in ((a, b), (b, a))]
    (ma, _, ea, ta, ca), (mb, _, eb, tb, cb) = sides
    ka, kb = (np.flatnonzero(c <= c.min() + 1) for c in (ca, cb))
    side = int(np.sqrt(fld.settings.pair_limit))
    if len(ka) * len(kb) > fld.settings.pair_limit:  # the least conflicting, earliest first
        ka = ka[np.lexsort((ma.finish[ka], ca[ka]))[:side]]
        kb = kb[np.lexsort((mb.finish[kb], cb[kb]))[:side]]
    p = pair_index(fld, a, b)
    limit = fld.need[p] + fld.pos.buffer[a] + fld.pos.buffer[b]
    ok = ~closer_pair(ea[ka], ta[ka], eb[kb], tb[kb], 0.5 * (fld.pos.l_beta[a]
                                                         + fld.pos.l_beta[b]), limit)
    finish = np.maximum(ma.finish[ka][:, None], mb.finish[kb][None])
    cost = ca[ka][:, None] + cb[kb][None] + (~ok) + 1e-3 * finish / max(deadline, 1)
    ties = np.argwhere(cost <= cost.min() + 1e-12)
    x, y = ties[rng.integers(len(ties))]
    for i, k, (m, q, e, t, _) in ((a, ka[x], sides[0]), (b, kb[y], sides[1])):
        nb, pid = fld.neighbours(i)
        hit, fid = candidate_conflicts(fld, state, i, e[k:k + 1], t[k:k + 1], nb, pid)
        apply_pick(state, i, pick_of(prof, m, k, i, q, e, t, hit[0], fid[0]), nb, pid)
    return not state.conflict[p]


def cluster_move(fld: SearchField, prof: Profiles, state: SearchState, a: int, b: int,
                 start: np.ndarray, deadline: int, settings: ScheduleSettings,
                 rng: np.random.Generator) -> bool:
    """Re-plan a conflicting pair and the positioners around it (up to
    ``cluster_size``, nearest first) one after another, in a few orders, with
    everyone else fixed; keep the first order that leaves the cluster free of
    conflicts, else the least conflicting one if better than before."""
    pos = fld.pos
    members = cluster_of(fld, a, b)
    before = snapshot_rows(state, members)
    best = (int(state.count[members].sum()), before)
    for attempt in range(fld.settings.cluster_orders):
        order = members if attempt == 0 else (
            members[[1, 0, *range(2, len(members))]] if attempt == 1
            else rng.permutation(members))
        placed = np.ones(pos.n, dtype=bool)
        placed[members] = False
        place_rows(fld, prof, state, order, placed, start, deadline, settings, rng)
        for i in members:
            refresh_row(fld, state, int(i))
        total = int(state.count[members].sum())
        if total < best[0]:
            best = (total, snapshot_rows(state, members))
        if total == 0:
            return True
        restore_rows(state, before)
    restore_rows(state, best[1])
    return best[0] == 0


def blockers_of(fld: SearchField, state: SearchState, rows: np.ndarray, start: np.ndarray,
                goal: np.ndarray) -> np.ndarray:
    """``rows`` and the neighbours whose current motions cross their start or goal
    poses (nearest first), ``cluster_size`` in all: who is in the way of what."""
    pos = fld.pos
    found = []
    for i in rows:
        nb, pid = fld.neighbours(int(i))
        limit = fld.need[pid] + pos.buffer[i] + pos.buffer[nb]
        e, t = forward_kinematics(pos.subset(np.array([i])), np.stack([start[i], goal[i]]))
        d = segment_distance(e[None], t[None], state.elbow[:, nb, None], state.tip[:, nb, None])
        found.append(nb[(d < limit[None, :, None]).any(axis=(0, 2))])
    return with_nearest(fld, rows, np.concatenate(found))


def cluster_of(fld: SearchField, a: int, b: int) -> np.ndarray:
    """Rows a, b and their neighbours nearest the pair's centre, ``cluster_size`` in all."""
    return with_nearest(fld, np.array([a, b]),
                         np.union1d(fld.neighbours(a)[0], fld.neighbours(b)[0]))


def with_nearest(fld: SearchField, rows: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """``rows`` and the ``candidates`` (not in rows) nearest their centre,
    ``cluster_size`` in all."""
    pos = fld.pos
    others = np.setdiff1d(candidates, rows)
    centre = pos.base[rows].mean(axis=0)
    others = others[np.argsort(np.linalg.norm(pos.base[others] - centre, axis=1),
                               kind="stable")][:max(fld.settings.cluster_size - len(rows),
                                                    0)]
    return np.concatenate([rows, others]).astype(np.int64)


def refresh_row(fld: SearchField, state: SearchState, i: int) -> None:
    """Recount row i's conflicts with all its neighbours as they are now."""
    nb, pid = fld.neighbours(i)
    hit, fid = candidate_conflicts(fld, state, i, state.elbow[None, :, i],
                                    state.tip[None, :, i], nb, pid)
    set_conflicts(state, i, hit[0], int(fid[0]), nb, pid)


def snapshot_rows(state: SearchState, rows: np.ndarray) -> dict:
    return {"rows": rows, "conflict": state.conflict.copy(), "count": state.count.copy(),
            **{k: getattr(state, k)[:, rows].copy() for k in ("q", "elbow", "tip")},
            **{k: getattr(state, k)[rows].copy() for k in ("fid", "family", "end_s")}}


def restore_rows(state: SearchState, snap: dict) -> None:
    rows = snap["rows"]
    state.conflict[:], state.count[:] = snap["conflict"], snap["count"]
    for k in ("q", "elbow", "tip"):
        getattr(state, k)[:, rows] = snap[k]
    for k in ("fid", "family", "end_s"):
        getattr(state, k)[rows] = snap[k]


def pair_index(fld: SearchField, a: int, b: int) -> int:
    nb, pid = fld.neighbours(a)
    return int(pid[np.flatnonzero(nb == b)[0]])


def closer_pair(ea: np.ndarray, ta: np.ndarray, eb: np.ndarray, tb: np.ndarray,
                half: np.ndarray | float, limit: np.ndarray | float) -> np.ndarray:
    """(A, B) bool: arm a (elbow ea, tip ta (A, T, 2)) comes closer than limit[b]
    mm to arm b (eb, tb (B, T, 2)) at some sample; half[b]: the two arms' mean
    length (see :func:`planner.kernels.closer_any`)."""
    half = np.broadcast_to(np.asarray(half, dtype=float), len(eb))
    limit = np.broadcast_to(np.asarray(limit, dtype=float), len(eb))
    return closer_any(ea, ta, eb, tb, half, limit)


def prioritised_pass(fld: SearchField, prof: Profiles, state: SearchState, start: np.ndarray,
                     deadline: int, settings: ScheduleSettings, rng: np.random.Generator) -> None:
    """First pass: longest moves first, each against those already placed."""
    order = np.argsort(-prof.duration[LINE], kind="stable")
    place_rows(fld, prof, state, order, np.zeros(fld.pos.n, dtype=bool), start, deadline,
           settings, rng)
    recount(fld, state)


def place_rows(fld: SearchField, prof: Profiles, state: SearchState, order: np.ndarray,
               placed: np.ndarray, start: np.ndarray, deadline: int, settings: ScheduleSettings,
               rng: np.random.Generator) -> None:
    """Prioritised planning: rows in ``order`` pick their best motion against the
    neighbours already ``placed`` (updated in place), ignoring the others."""
    for i in order:
        nb, pid = fld.neighbours(int(i))
        keep = placed[nb]
        pick = pick_motion(fld, prof, state, int(i), start, deadline, nb[keep], pid[keep],
                     settings, rng, 0.0)
        if pick is not None:
            apply_pick(state, int(i), pick, nb[keep], pid[keep])
        placed[i] = True


def united_state(fld: SearchField, parts: Sequence[tuple[np.ndarray, SearchState]], t_count: int
                ) -> SearchState:
    """One state of the whole field from the states of disjoint sets of rows
    (each padded with its last samples to the longest), its conflicts counted
    anew over every pair."""
    t_count = max([t_count] + [len(part.q) for _, part in parts])
    n = fld.pos.n
    arrays = {name: np.empty((t_count, n, 2)) for name in ("q", "elbow", "tip")}
    fid, family, end_s = (np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                          np.zeros(n))
    for rows, part in parts:
        part = copy.copy(part)
        part.grow(t_count)
        for name, a in arrays.items():
            a[:, rows] = getattr(part, name)
        fid[rows], family[rows], end_s[rows] = part.fid, part.family, part.end_s
    state = SearchState(arrays["q"], arrays["elbow"], arrays["tip"],
                   np.zeros(len(fld.pairs), dtype=bool), fid, np.zeros(n, dtype=np.int64),
                   family, end_s)
    recount(fld, state)
    return state


def recount(fld: SearchField, state: SearchState) -> None:
    state.conflict[:] = pair_conflicts(fld, state.elbow, state.tip)
    state.count[:] = state.fid + np.bincount(fld.pairs[state.conflict].ravel(),
                                             minlength=fld.pos.n)


def result_of(state: SearchState, fld: SearchField, goal: np.ndarray, dt: float, stretch: float,
              iterations: int, rng: np.random.Generator) -> ScheduleResult:
    makespan = float(state.end_s.max(initial=0.0))
    k_count = int(np.ceil(makespan / dt - 1e-9))
    times = np.append(np.arange(k_count) * dt, makespan) if makespan > 0 else np.array([0.0])
    state.grow(k_count + 1)
    q = state.q[:len(times)].copy()
    q[-1] = goal
    left = fld.pairs[state.conflict]
    return ScheduleResult(converged=not (state.count > 0).any(), times=times, q=q,
                          family=state.family.copy(), stretch=stretch,
                          iterations=iterations, conflicts=left,
                          continuation=(state, rng))   # resume copies it
