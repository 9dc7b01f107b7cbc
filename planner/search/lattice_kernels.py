"""Compiled kernels of the lattice search (numba, cached): the clearance of a pose
or a piece to the neighbours' arms and fiducials, the lazily filled rest table, and
A* over (waypoint, time) states with a binary heap."""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.kernels import SKIP_MARGIN_MM, arm_xy, point_segment_xy, segment_distance_xy

#: Cell states of the lazily filled rest table: not yet tested, clear, blocked.
UNKNOWN, CLEAR, BLOCKED = 0, 1, 2


@numba.njit(cache=True)
def pose_slack(geo, qa: float, qb: float, k: int) -> float:
    """How far (mm) row pose (qa, qb) deg at grid step k is from coming closer
    than its limit to a neighbour (``geo``: see :func:`lattice_geometry`) or a
    fiducial, at least; -1 where it does. (To a neighbour whose midpoint is past
    its screening distance, the excess of that distance.)"""
    arm = geo[0]
    ex, ey, tx, ty = arm_xy(arm[0], arm[1], arm[4], arm[2], arm[3], qa, qb)
    return arm_slack(geo, ex, ey, tx, ty, k)


@numba.njit(cache=True)
def arm_slack(geo, ex: float, ey: float, tx: float, ty: float, k: int) -> float:
    """:func:`pose_slack` of the row's beta arm from elbow (ex, ey) to tip (tx,
    ty) mm at grid step k."""
    obs_elbow, obs_tip, limit, reach2 = geo[1], geo[2], geo[3], geo[4]
    fid_xy, fid_limit, reach = geo[5], geo[6], geo[7]
    t = min(k, obs_elbow.shape[0] - 1)
    slack = np.inf
    for j in range(limit.shape[0]):
        mx = 0.5 * (ex + tx - obs_elbow[t, j, 0] - obs_tip[t, j, 0])
        my = 0.5 * (ey + ty - obs_elbow[t, j, 1] - obs_tip[t, j, 1])
        m2 = mx * mx + my * my
        if m2 >= reach2[j]:
            within = reach[j] + slack        # the root only where it could be the least
            if m2 < within * within:
                slack = min(slack, math.sqrt(m2) - reach[j])
            continue
        d = segment_distance_xy(ex, ey, tx, ty, obs_elbow[t, j, 0], obs_elbow[t, j, 1],
                                obs_tip[t, j, 0], obs_tip[t, j, 1])
        if d < limit[j]:
            return -1.0
        slack = min(slack, d - limit[j])
    for f in range(fid_limit.shape[0]):
        d = point_segment_xy(fid_xy[f, 0], fid_xy[f, 1], ex, ey, tx, ty)
        if d < fid_limit[f]:
            return -1.0
        slack = min(slack, d - fid_limit[f])
    return slack


@numba.njit(cache=True)
def pose_blocked(geo, qa: float, qb: float, k: int) -> bool:
    """Row pose (qa, qb) deg at grid step k comes closer than its limit to a
    neighbour (``geo``: see :func:`lattice_geometry`) or a fiducial."""
    return pose_slack(geo, qa, qb, k) < 0.0


@numba.njit(cache=True)
def rest_clear(geo, grid: np.ndarray, rest: np.ndarray, w: int, k: int) -> bool:
    """Resting on waypoint w is clear at grid step k (``rest`` (W, T) filled in;
    with it, the steps after k that the neighbours cannot reach yet, their
    travel (``geo``) short of the pose's slack at k)."""
    if rest[w, k] == UNKNOWN:
        slack = pose_slack(geo, grid[w, 0], grid[w, 1], k)
        if slack < 0.0:
            rest[w, k] = BLOCKED
            return False
        rest[w, k] = CLEAR
        travel = geo[8]
        last = len(travel) - 1
        reach = travel[min(k, last)] + slack - SKIP_MARGIN_MM
        u = k + 1
        while u < rest.shape[1] and travel[min(u, last)] < reach:
            rest[w, u] = CLEAR
            u += 1
    return rest[w, k] == CLEAR


@numba.njit(cache=True)
def rest_row(geo, grid: np.ndarray, rest: np.ndarray, w: int) -> np.ndarray:
    """(T,) bool: resting on waypoint w is clear at each grid step."""
    out = np.empty(rest.shape[1], dtype=np.bool_)
    for k in range(rest.shape[1]):
        out[k] = rest_clear(geo, grid, rest, w, k)
    return out


@numba.njit(cache=True)
def clear_from(geo, grid: np.ndarray, rest: np.ndarray, w: int, k0: int, k1: int) -> bool:
    """Resting on waypoint w is clear from grid step k0 to k1 (both capped at the
    horizon's last)."""
    last = rest.shape[1] - 1
    for k in range(min(k0, last), min(k1, last) + 1):
        if not rest_clear(geo, grid, rest, w, k):
            return False
    return True


@numba.njit(cache=True)
def piece_blocked(geo, grid: np.ndarray, bank: np.ndarray, start: int, length: int, w: int, t: int,
                  k0: int, arms: np.ndarray, known: np.ndarray, at: int) -> bool:
    """The piece from waypoint w to t leaving at step k0, path parameter
    bank[start:start + length] at its steps, comes too close somewhere. After
    a clear step, the steps are skipped at which the arm (no point of it moves
    further than l_alpha |d alpha| + l_beta |d alpha + d beta| along the
    straight joint path) and the neighbours (their travel, ``geo``) cannot
    have used up its slack yet: none of them could be blocked. The arm's
    elbow and tip (x, y, x, y) mm at the piece's j-th step are arms[at + j],
    once known[at + j]: computed the first time, kept for the same piece
    leaving at other steps."""
    d_a, d_b = grid[t, 0] - grid[w, 0], grid[t, 1] - grid[w, 1]
    arm, travel = geo[0], geo[8]
    rate = (arm[2] * abs(d_a) + arm[3] * abs(d_a + d_b)) * (math.pi / 180.0) \
        * (1.0 + 1e-9) + 1e-12                     # mm per unit of path parameter
    last = len(travel) - 1
    j = 0
    while j < length:
        s = bank[start + j]
        c = at + j
        if not known[c]:
            arms[c, 0], arms[c, 1], arms[c, 2], arms[c, 3] = arm_xy(
                arm[0], arm[1], arm[4], arm[2], arm[3], grid[w, 0] + s * d_a,
                grid[w, 1] + s * d_b)
            known[c] = True
        slack = arm_slack(geo, arms[c, 0], arms[c, 1], arms[c, 2], arms[c, 3], k0 + j)
        if slack < 0.0:
            return True
        reach = travel[min(k0 + j, last)] + slack - SKIP_MARGIN_MM
        j += 1
        while j < length and rate * abs(bank[start + j] - s) + travel[min(k0 + j, last)] < reach:
            j += 1
    return False


@numba.njit(cache=True)
def heap_less(e_f: np.ndarray, i: int, j: int) -> bool:
    return e_f[i] < e_f[j] or (e_f[i] == e_f[j] and i < j)


@numba.njit(cache=True)
def heap_push(heap: np.ndarray, size: int, e_f: np.ndarray, entry: int) -> int:
    at = size
    heap[at] = entry
    while at > 0:
        up = (at - 1) >> 1
        if not heap_less(e_f, heap[at], heap[up]):
            break
        heap[at], heap[up] = heap[up], heap[at]
        at = up
    return size + 1


@numba.njit(cache=True)
def heap_pop(heap: np.ndarray, size: int, e_f: np.ndarray) -> int:
    top = heap[0]
    size -= 1
    heap[0] = heap[size]
    at = 0
    while True:
        left, right, least = 2 * at + 1, 2 * at + 2, at
        if left < size and heap_less(e_f, heap[left], heap[least]):
            least = left
        if right < size and heap_less(e_f, heap[right], heap[least]):
            least = right
        if least == at:
            return top
        heap[at], heap[least] = heap[least], heap[at]
        at = least


@numba.njit(cache=True)
def push_state(state: int, w: int, c: int, lat, geo, front, parent: np.ndarray) -> None:
    """Frontier entries from ``state`` (waypoint w, time unit c): a wait, and each
    move from w (see :func:`search_path`'s description of the search)."""
    (grid, g0, deadline, w_steps, earliest_move, n_units, heuristic, fastest, mv_ptr,
     mv_target, mv_prof, bank, bank_ptr, rest, clear_after) = lat
    heap, e_f, e_state, e_prev, e_move, count = front
    k0 = c * w_steps
    nxt = w * n_units + c + 1
    if (c + 1) * w_steps <= deadline and parent[nxt] == -1 \
            and max(k0 + w_steps, earliest_move) + fastest[w] <= deadline \
            and clear_from(geo, grid, rest, w, k0, k0 + w_steps):
        e = count[1]
        e_f[e], e_state[e], e_prev[e], e_move[e] = c + 1 + heuristic[w], nxt, state, -1
        count[0] = heap_push(heap, count[0], e_f, e)
        count[1] += 1
    if k0 < earliest_move:
        return
    last = rest.shape[1] - 1
    for m in range(mv_ptr[w], mv_ptr[w + 1]):
        t = mv_target[m]
        arrive = k0 + bank_ptr[mv_prof[m] + 1] - bank_ptr[mv_prof[m]] - 1
        if arrive > deadline:
            continue
        c1 = -(-arrive // w_steps)
        done = t == g0 and clear_after[min(arrive, last)]
        if not done and max(arrive, earliest_move) + fastest[t] > deadline:
            continue
        nxt = grid.shape[0] * n_units + c1 if done else t * n_units + c1
        if parent[nxt] == -1:
            e = count[1]
            e_f[e] = c1 + (0.0 if done else heuristic[t])
            e_state[e], e_prev[e], e_move[e] = nxt, state, m
            count[0] = heap_push(heap, count[0], e_f, e)
            count[1] += 1


@numba.njit(cache=True)
def astar(lat, geo, s0: int, max_expansions: int, batch: int, max_moves: int):
    """The lazy A* of :func:`search_path` over states (waypoint, time unit) and
    the goal's "done" states (one per time unit, after all the others): the moves
    (K, 3) int64 (move index, its start step, its arrival step) of the path
    found, in order (None when there is none), the expansions and the states
    reached."""
    (grid, g0, deadline, w_steps, earliest_move, n_units, heuristic, fastest, mv_ptr,
     mv_target, mv_prof, bank, bank_ptr, rest, clear_after) = lat
    n_way = grid.shape[0]
    parent = np.full(n_way * n_units + n_units, -1, dtype=np.int64)    # entry; -2 start
    cap = (max_expansions + batch + 1) * (max_moves + 1)
    heap = np.empty(cap, dtype=np.int64)
    e_f = np.empty(cap)
    e_state = np.empty(cap, dtype=np.int64)
    e_prev = np.empty(cap, dtype=np.int64)
    e_move = np.empty(cap, dtype=np.int64)
    count = np.zeros(2, dtype=np.int64)     # heap size, entries
    front = (heap, e_f, e_state, e_prev, e_move, count)
    # Each move's arm samples, computed once (a piece is tested at many start steps).
    at = np.empty(len(mv_prof) + 1, dtype=np.int64)
    at[0] = 0
    for m in range(len(mv_prof)):
        at[m + 1] = at[m] + bank_ptr[mv_prof[m] + 1] - bank_ptr[mv_prof[m]]
    arms = np.empty((at[-1], 4))
    known = np.zeros(at[-1], dtype=np.bool_)
    parent[s0 * n_units] = -2
    reached = 1
    push_state(s0 * n_units, s0, 0, lat, geo, front, parent)
    expansions = 0
    taken = np.empty(batch, dtype=np.int64)
    while count[0] > 0 and expansions < max_expansions:
        size = 0
        while count[0] > 0 and size < batch:
            e = heap_pop(heap, count[0], e_f)
            count[0] -= 1
            if parent[e_state[e]] == -1:
                taken[size] = e
                size += 1
        for b in range(size):
            e = taken[b]
            state = e_state[e]
            if parent[state] != -1:
                continue
            m = e_move[e]
            if m >= 0:
                w, t = e_prev[e] // n_units, mv_target[m]
                k0 = (e_prev[e] % n_units) * w_steps
                p = mv_prof[m]
                length = bank_ptr[p + 1] - bank_ptr[p]
                if piece_blocked(geo, grid, bank, bank_ptr[p], length, w, t, k0, arms,
                                  known, at[m]):
                    continue
                if state < n_way * n_units and not clear_from(
                        geo, grid, rest, t, k0 + length - 1, (state % n_units) * w_steps):
                    continue
            parent[state] = e
            reached += 1
            if state >= n_way * n_units:
                return True, chain_of(parent, e_prev, e_move, state, n_units, w_steps,
                                    bank_ptr, mv_prof), expansions, reached
            expansions += 1
            push_state(state, state // n_units, state % n_units, lat, geo, front, parent)
    return False, np.zeros((0, 3), dtype=np.int64), expansions, reached


@numba.njit(cache=True)
def chain_of(parent: np.ndarray, e_prev: np.ndarray, e_move: np.ndarray, end: int, n_units: int,
             w_steps: int, bank_ptr: np.ndarray, mv_prof: np.ndarray) -> np.ndarray:
    """(K, 3) int64: the moves (index, start step, arrival step) on the way to ``end``."""
    out = []
    state = end
    while parent[state] != -2:
        e = parent[state]
        if e_move[e] >= 0:
            k0 = (e_prev[e] % n_units) * w_steps
            p = mv_prof[e_move[e]]
            out.append((e_move[e], k0, k0 + bank_ptr[p + 1] - bank_ptr[p] - 1))
        state = e_prev[e]
    chain = np.empty((len(out), 3), dtype=np.int64)
    for k in range(len(out)):
        chain[k, 0], chain[k, 1], chain[k, 2] = out[len(out) - 1 - k]
    return chain
