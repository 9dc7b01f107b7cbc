"""Space-time lattice search: one positioner's path among neighbours that move as fixed.

Where the schedule's motion families leave a positioner in conflict, this finds
it a motion of any shape: a chain of Ruckig rest-to-rest pieces between the
waypoints of a coarse joint lattice (alpha and beta every ``step_deg``, plus
the start, goal and folded values), with waits, that keeps every clearance to
the neighbours' current trajectories and to fiducials at every grid sample.
It is A* over states (waypoint, time), time in units of ``wait_steps`` grid
steps (pieces start on those), cost the arrival time, heuristic the
time-optimal straight move to the goal; a piece may span up to ``reach``
lattice steps per joint, and every state may also go straight to the goal.
A path is accepted when the positioner can then rest on its goal to the end of
the horizon. The search is compiled (numba; the first compiles it, cached
beside this file); each positioner's lattice and pieces are kept between its
searches (:class:`RestToRest`).

Pieces start at rest on the grid and end at rest, so their samples (and waits
between them) keep the secant velocity and finite-difference acceleration
limits the schedule's own pieces keep.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from ruckig import Synchronization

from ..model.errors import SettingsError
from ..model.kernels import SKIP_MARGIN_MM, arm_xy, point_segment_xy, segment_distance_xy
from ..model.scenario import Positioners
from ..retime.timing import rest_to_rest

log = logging.getLogger(__name__)

#: Masks of one joint's part of a joint-space move.
EYE = (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
#: Moves taken off the frontier together (their clearances tested in one call).
BATCH = 16


@dataclass(frozen=True)
class LatticeSettings:
    """step_deg: lattice spacing of both joints; reach: lattice steps per joint a
    piece may span; wait_steps: grid steps per search time unit; max_expansions:
    states expanded before giving up."""

    step_deg: float = 30.0
    reach: int = 2
    wait_steps: int = 15
    max_expansions: int = 400

    def __post_init__(self) -> None:
        if not self.step_deg > 0:
            raise SettingsError("step_deg", self.step_deg, "must be > 0")
        if self.reach < 1 or self.wait_steps < 1 or self.max_expansions < 1:
            raise SettingsError("reach/wait_steps/max_expansions",
                                (self.reach, self.wait_steps, self.max_expansions),
                                "must be >= 1")


@dataclass(frozen=True)
class Obstacles:
    """What one positioner keeps clear of, on the grid: neighbours' beta arms
    elbow, tip (T, m, 2) mm (after the last row they rest as there), with the
    segment distance each needs, limit (m,) mm, and their beta lengths l_beta (m,)
    mm; fiducial centres fid_xy (f, 2) mm with the point-segment distance each
    needs, fid_limit (f,) mm."""

    elbow: np.ndarray
    tip: np.ndarray
    limit: np.ndarray
    l_beta: np.ndarray
    fid_xy: np.ndarray
    fid_limit: np.ndarray


@dataclass(frozen=True)
class LatticePath:
    """q (T, 2) deg sampled on the grid; start_s / end_s: exact start of the first
    piece and end of the last (s); pieces; expansions used."""

    q: np.ndarray
    start_s: float
    end_s: float
    pieces: int
    expansions: int


def lattice_values(lo: float, hi: float, step: float, extra: tuple[float, ...]) -> np.ndarray:
    """Sorted distinct lattice values of one joint in [lo, hi] (deg)."""
    values = np.concatenate([np.arange(lo, hi + 1e-9, step), [hi], extra])
    values = np.unique(np.round(np.clip(values, lo, hi), 9))
    return values[np.concatenate([[True], np.diff(values) > 1e-6])]


class RestToRest:
    """Rest-to-rest profiles of one positioner, by joint deltas (cached): samples
    s (L + 1,) of the path parameter at grid steps, s[L] = 1, and the duration;
    and the lattices of its last searches (LATTICES_KEPT). One may serve every
    search of that positioner on the same grid and limits."""

    def __init__(self, pos: Positioners, i: int, dt: float, limit_margin: float) -> None:
        self.v, self.a, self.j = (lim[i] * limit_margin for lim in (pos.vmax, pos.amax,
                                                                    pos.jmax))
        self.dt = dt
        self.cache: dict[tuple[float, float], tuple[np.ndarray, float]] = {}
        self.lattices: dict[tuple, _Lattice] = {}   # see :func:`_lattice`

    def get(self, deltas: np.ndarray) -> list[tuple[np.ndarray, float]]:
        keys = list(map(tuple, np.round(np.abs(deltas), 6).tolist()))
        new = sorted({k for k in keys if k not in self.cache})
        if new:
            dq = np.maximum(np.array(new), 1e-12)
            scale = lambda lim: (lim[None] / dq).min(axis=1)  # noqa: E731
            tr = rest_to_rest(np.zeros(len(new)), np.ones(len(new)), scale(self.v),
                               scale(self.a), scale(self.j), Synchronization.No)
            durations = np.asarray(tr.independent_min_durations)
            steps = np.ceil(durations / self.dt - 1e-9).astype(int)
            s = np.array([tr.at_time(k * self.dt)[0] for k in range(int(steps.max()) + 1)])
            for c, key in enumerate(new):
                prof = np.clip(s[:steps[c] + 1, c], 0.0, 1.0)
                prof[-1] = 1.0
                self.cache[key] = (prof, float(durations[c]))
        return [self.cache[k] for k in keys]


def _screen(pos: Positioners, i: int, obs: Obstacles) -> np.ndarray:
    """(m,) mm: the midpoint distance under which row i's arm and each
    neighbour's may be too close (half lengths plus the limit)."""
    return obs.limit + 0.5 * (pos.l_beta[i] + obs.l_beta)


def search_path(pos: Positioners, i: int, start: np.ndarray, goal: np.ndarray,
                obs: Obstacles, dt: float, deadline: int, horizon: int,
                settings: LatticeSettings | None = None,
                limit_margin: float = 0.995, earliest_move: int = 0,
                profiles: RestToRest | None = None) -> LatticePath | None:
    """Row i's earliest lattice path from ``start`` to ``goal`` (2,) deg, arriving
    by grid step ``deadline`` and clear of ``obs`` until step ``horizon - 1``,
    resting on its start until step ``earliest_move`` at least; ``None`` when the
    search finds none within its budget. ``profiles``: row i's, for dt and
    limit_margin (kept between searches; a new one if not given).

    Lazy A* (compiled: :func:`_astar`): a move is tested only when it comes off
    the frontier, BATCH at a time; states are (waypoint, time unit), closed on
    arrival; from a state, a wait of one time unit, or a piece to each waypoint
    within ``reach`` lattice steps per joint and to the goal; a state that cannot
    arrive by the deadline even at each joint's own time-optimal speed is never
    pushed."""
    st = settings or LatticeSettings()
    pieces = profiles or RestToRest(pos, i, dt, limit_margin)
    lat = _lattice(pos, i, start, goal, st, pieces)
    grid = lat.grid
    s0 = _nearest(lat.axes, start)
    geo = lattice_geometry(pos, i, obs)
    rest = np.zeros((len(grid), horizon), dtype=np.int8)
    # clear_after[t]: the goal pose stays clear from step t to the end.
    clear_after = np.flip(np.logical_and.accumulate(np.flip(rest_row(geo, grid, rest,
                                                                      lat.g0))))
    if not _rest_clear(geo, grid, rest, s0, 0) or not clear_after[:deadline + 1].any():
        return None     # blocked at the start, or the goal is not clear from any time
    moves = lat.moves
    search = (grid, lat.g0, int(deadline), int(st.wait_steps), int(earliest_move),
              int(deadline) // st.wait_steps + 2, lat.heuristic, lat.fastest, moves.ptr,
              moves.target, moves.profile, moves.bank, moves.bank_ptr, rest, clear_after)
    found, chain, expansions, reached = _astar(search, geo, s0, st.max_expansions, BATCH,
                                               lat.max_moves)
    if not found:
        log.debug("row %d: no lattice path (%d expansions, %d states reached)", i,
                  expansions, reached)
        return None
    return _path(grid, moves, chain, start, goal, horizon, dt, expansions)


class _Lattice(NamedTuple):
    """A lattice of one positioner: its joint values axes (2 arrays), waypoints
    grid (W, 2) deg (flat index a len(axes[1]) + b), the goal's g0; per
    waypoint, the time units to the goal at least (heuristic (W,), by the
    straight move), and the grid steps (fastest (W,) int, by each joint's own
    time-optimal move: a chain of rest-to-rest pieces is no faster); its moves,
    at most max_moves from a waypoint."""

    axes: tuple[np.ndarray, np.ndarray]
    grid: np.ndarray
    g0: int
    heuristic: np.ndarray
    fastest: np.ndarray
    moves: _Moves
    max_moves: int


def _nearest(axes: tuple[np.ndarray, np.ndarray], pose: np.ndarray) -> int:
    """The waypoint nearest ``pose`` (2,) deg, joint by joint."""
    return (int(np.argmin(np.abs(axes[0] - pose[0]))) * len(axes[1])
            + int(np.argmin(np.abs(axes[1] - pose[1]))))


#: Lattices each positioner's :class:`RestToRest` keeps (its searches forward and
#: backward in time, between the same poses, share two).
LATTICES_KEPT = 2


def _lattice(pos: Positioners, i: int, start: np.ndarray, goal: np.ndarray,
             st: LatticeSettings, pieces: RestToRest) -> _Lattice:
    """Row i's lattice through ``start`` and ``goal`` (2,) deg (kept in ``pieces``)."""
    lo, hi = pos.joint_range[i, :, 0], pos.joint_range[i, :, 1]
    axes = tuple(lattice_values(lo[j], hi[j], st.step_deg, (start[j], goal[j]))
                 for j in range(2))
    key = (axes[0].tobytes(), axes[1].tobytes(), np.asarray(goal, float).tobytes(),
           st.reach, st.wait_steps)
    if key in pieces.lattices:
        return pieces.lattices[key]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    d_goal = grid - goal
    to_goal = np.array([d for _, d in pieces.get(d_goal)])
    per_joint = [np.array([d for _, d in pieces.get(d_goal * mask)]) for mask in EYE]
    g0 = _nearest(axes, goal)
    moves = _moves(grid, len(axes[0]), len(axes[1]), g0, st.reach, pieces)
    lat = _Lattice(axes, grid, g0, np.ceil(to_goal / (pieces.dt * st.wait_steps) - 1e-9),
                   np.ceil(np.maximum(*per_joint) / pieces.dt - 1e-6).astype(np.int64),
                   moves, int(np.diff(moves.ptr).max()))
    if len(pieces.lattices) >= LATTICES_KEPT:
        pieces.lattices.pop(next(iter(pieces.lattices)))
    pieces.lattices[key] = lat
    return lat


class _Moves(NamedTuple):
    """The moves of a lattice: those from waypoint w are ptr[w]:ptr[w + 1], to
    waypoints target (M,) (ascending), from origin (M,), with rest-to-rest
    profile (M,): path parameter bank[bank_ptr[p]:bank_ptr[p + 1]] at its grid
    steps (the last 1), duration[p] s."""

    ptr: np.ndarray
    target: np.ndarray
    origin: np.ndarray
    profile: np.ndarray
    bank: np.ndarray
    bank_ptr: np.ndarray
    duration: np.ndarray


def _moves(grid: np.ndarray, n_a: int, n_b: int, g0: int, reach: int,
           pieces: RestToRest) -> _Moves:
    """Every waypoint's moves: to those within ``reach`` lattice steps per joint,
    and to the goal g0 (waypoints are flat indices a n_b + b of ``grid``)."""
    n_way = n_a * n_b
    wa, wb = np.divmod(np.arange(n_way), n_b)
    d = np.arange(-reach, reach + 1)
    da, db = (x.ravel() for x in np.meshgrid(d, d, indexing="ij"))
    da, db = da[(da != 0) | (db != 0)], db[(da != 0) | (db != 0)]
    ta, tb = wa[:, None] + da[None], wb[:, None] + db[None]
    inside = (ta >= 0) & (ta < n_a) & (tb >= 0) & (tb < n_b)
    to_goal = np.where(np.arange(n_way) == g0, n_way, g0)
    target = np.sort(np.column_stack([np.where(inside, ta * n_b + tb, n_way), to_goal]),
                     axis=1)
    target[:, 1:][target[:, 1:] == target[:, :-1]] = n_way     # the goal once
    target = np.sort(target, axis=1)
    valid = target < n_way
    counts = valid.sum(axis=1)
    origin = np.repeat(np.arange(n_way), counts)
    target = target[valid]
    # Each move's profile by its joint deltas rounded to 1e-6 deg (RestToRest's
    # keys), as one int64 per move: np.unique on rows of floats takes 10x longer.
    micro = np.rint(np.abs(grid[target] - grid[origin]) * 1e6).astype(np.int64)
    codes, profile = np.unique(micro[:, 0] << 32 | micro[:, 1], return_inverse=True)
    found = pieces.get(np.column_stack([codes >> 32, codes & 0xFFFFFFFF]) / 1e6)
    bank_ptr = np.concatenate([[0], np.cumsum([len(p) for p, _ in found])])
    return _Moves(np.concatenate([[0], np.cumsum(counts)]), target, origin,
                  profile.reshape(-1), np.concatenate([p for p, _ in found]), bank_ptr,
                  np.array([dur for _, dur in found]))


def lattice_geometry(pos: Positioners, i: int, obs: Obstacles) -> tuple:
    """What :func:`_pose_slack` needs of row i and its obstacles: (base x, y,
    l_alpha, l_beta, alpha_offset), the neighbours' arms, limits and squared
    screening distances (:func:`_screen`), the fiducials and their limits; the
    screening distances, and how far the neighbours' arms have moved by each
    step (:func:`_obstacle_travel`)."""
    arm = np.array([pos.base[i, 0], pos.base[i, 1], pos.l_alpha[i], pos.l_beta[i],
                    pos.alpha_offset[i]], dtype=float)
    c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
    elbow, tip, reach = c(obs.elbow), c(obs.tip), c(_screen(pos, i, obs))
    return (arm, elbow, tip, c(obs.limit), reach * reach, c(obs.fid_xy).reshape(-1, 2),
            c(obs.fid_limit), reach, _obstacle_travel(elbow, tip))


@numba.njit(cache=True)
def _obstacle_travel(elbow: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """(T,) mm: how far the neighbours' arms (elbow, tip (T, m, 2) mm) have
    moved by each step, the fastest end of any of them step by step (a little
    over, against rounding): none moves further between steps k < u than
    travel[u] - travel[k]."""
    out = np.zeros(elbow.shape[0])
    total = 0.0
    for k in range(elbow.shape[0] - 1):
        step = 0.0
        for j in range(elbow.shape[1]):
            ex, ey = elbow[k + 1, j, 0] - elbow[k, j, 0], elbow[k + 1, j, 1] - elbow[k, j, 1]
            tx, ty = tip[k + 1, j, 0] - tip[k, j, 0], tip[k + 1, j, 1] - tip[k, j, 1]
            step = max(step, ex * ex + ey * ey, tx * tx + ty * ty)
        if step > 0.0:                                   # all at rest: no travel
            total += math.sqrt(step) * (1.0 + 1e-9) + 1e-12
        out[k + 1] = total
    return out


def _path(grid: np.ndarray, moves: _Moves, chain: np.ndarray, start: np.ndarray,
          goal: np.ndarray, horizon: int, dt: float, expansions: int) -> LatticePath:
    """Samples (T, 2) of the chain (K, 3) of moves (index, start step, arrival step)."""
    q = np.repeat(np.asarray(start, float)[None], horizon, axis=0)
    for m, k0, arrive in chain:
        p = moves.profile[m]
        origin, end = grid[moves.origin[m]], grid[moves.target[m]]
        prof = moves.bank[moves.bank_ptr[p]:moves.bank_ptr[p + 1]]
        q[k0:arrive + 1] = origin[None] + prof[:, None] * (end - origin)[None]
        q[arrive + 1:] = end
    q[-1] = goal
    start_s = chain[0, 1] * dt if len(chain) else 0.0
    end_s = chain[-1, 1] * dt + moves.duration[moves.profile[chain[-1, 0]]] if len(chain) \
        else 0.0
    return LatticePath(q, float(start_s), float(end_s), len(chain), expansions)


def latest_path(pos: Positioners, i: int, start: np.ndarray, goal: np.ndarray,
                obs: Obstacles, dt: float, deadline: int, horizon: int,
                settings: LatticeSettings | None = None,
                limit_margin: float = 0.995, profiles: RestToRest | None = None
                ) -> LatticePath | None:
    """Like :func:`search_path`, but the path that leaves ``start`` as late as it
    can: the same search backwards in time, from the goal at the deadline. (A
    rest-to-rest piece played backwards is one, within the same limits.)"""
    last = horizon - 1
    back = Obstacles(obs.elbow[last::-1], obs.tip[last::-1], obs.limit, obs.l_beta,
                     obs.fid_xy, obs.fid_limit)
    path = search_path(pos, i, goal, start, back, dt, last, horizon, settings, limit_margin,
                       earliest_move=last - deadline, profiles=profiles)
    if path is None:
        return None
    q = path.q[::-1].copy()
    q[0] = start
    return LatticePath(q, last * dt - path.end_s, last * dt - path.start_s, path.pieces,
                       path.expansions)


#: Cell states of the lazily filled rest table: not yet tested, clear, blocked.
_UNKNOWN, _CLEAR, _BLOCKED = 0, 1, 2


@numba.njit(cache=True)
def _pose_slack(geo, qa: float, qb: float, k: int) -> float:
    """How far (mm) row pose (qa, qb) deg at grid step k is from coming closer
    than its limit to a neighbour (``geo``: see :func:`lattice_geometry`) or a
    fiducial, at least; -1 where it does. (To a neighbour whose midpoint is past
    its screening distance, the excess of that distance.)"""
    arm = geo[0]
    ex, ey, tx, ty = arm_xy(arm[0], arm[1], arm[4], arm[2], arm[3], qa, qb)
    return _arm_slack(geo, ex, ey, tx, ty, k)


@numba.njit(cache=True)
def _arm_slack(geo, ex: float, ey: float, tx: float, ty: float, k: int) -> float:
    """:func:`_pose_slack` of the row's beta arm from elbow (ex, ey) to tip (tx,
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
    return _pose_slack(geo, qa, qb, k) < 0.0


@numba.njit(cache=True)
def _rest_clear(geo, grid: np.ndarray, rest: np.ndarray, w: int, k: int) -> bool:
    """Resting on waypoint w is clear at grid step k (``rest`` (W, T) filled in;
    with it, the steps after k that the neighbours cannot reach yet, their
    travel (``geo``) short of the pose's slack at k)."""
    if rest[w, k] == _UNKNOWN:
        slack = _pose_slack(geo, grid[w, 0], grid[w, 1], k)
        if slack < 0.0:
            rest[w, k] = _BLOCKED
            return False
        rest[w, k] = _CLEAR
        travel = geo[8]
        last = len(travel) - 1
        reach = travel[min(k, last)] + slack - SKIP_MARGIN_MM
        u = k + 1
        while u < rest.shape[1] and travel[min(u, last)] < reach:
            rest[w, u] = _CLEAR
            u += 1
    return rest[w, k] == _CLEAR


@numba.njit(cache=True)
def rest_row(geo, grid: np.ndarray, rest: np.ndarray, w: int) -> np.ndarray:
    """(T,) bool: resting on waypoint w is clear at each grid step."""
    out = np.empty(rest.shape[1], dtype=np.bool_)
    for k in range(rest.shape[1]):
        out[k] = _rest_clear(geo, grid, rest, w, k)
    return out


@numba.njit(cache=True)
def _clear_from(geo, grid: np.ndarray, rest: np.ndarray, w: int, k0: int, k1: int) -> bool:
    """Resting on waypoint w is clear from grid step k0 to k1 (both capped at the
    horizon's last)."""
    last = rest.shape[1] - 1
    for k in range(min(k0, last), min(k1, last) + 1):
        if not _rest_clear(geo, grid, rest, w, k):
            return False
    return True


@numba.njit(cache=True)
def piece_blocked(geo, grid: np.ndarray, bank: np.ndarray, start: int, length: int,
                   w: int, t: int, k0: int, arms: np.ndarray, known: np.ndarray,
                   at: int) -> bool:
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
        slack = _arm_slack(geo, arms[c, 0], arms[c, 1], arms[c, 2], arms[c, 3], k0 + j)
        if slack < 0.0:
            return True
        reach = travel[min(k0 + j, last)] + slack - SKIP_MARGIN_MM
        j += 1
        while j < length and rate * abs(bank[start + j] - s) + travel[min(k0 + j, last)] < reach:
            j += 1
    return False


@numba.njit(cache=True)
def _less(e_f: np.ndarray, i: int, j: int) -> bool:
    return e_f[i] < e_f[j] or (e_f[i] == e_f[j] and i < j)


@numba.njit(cache=True)
def _heap_push(heap: np.ndarray, size: int, e_f: np.ndarray, entry: int) -> int:
    at = size
    heap[at] = entry
    while at > 0:
        up = (at - 1) >> 1
        if not _less(e_f, heap[at], heap[up]):
            break
        heap[at], heap[up] = heap[up], heap[at]
        at = up
    return size + 1


@numba.njit(cache=True)
def _heap_pop(heap: np.ndarray, size: int, e_f: np.ndarray) -> int:
    top = heap[0]
    size -= 1
    heap[0] = heap[size]
    at = 0
    while True:
        left, right, least = 2 * at + 1, 2 * at + 2, at
        if left < size and _less(e_f, heap[left], heap[least]):
            least = left
        if right < size and _less(e_f, heap[right], heap[least]):
            least = right
        if least == at:
            return top
        heap[at], heap[least] = heap[least], heap[at]
        at = least


@numba.njit(cache=True)
def _push(state: int, w: int, c: int, lat, geo, front, parent: np.ndarray) -> None:
    """Frontier entries from ``state`` (waypoint w, time unit c): a wait, and each
    move from w (see :func:`search_path`'s description of the search)."""
    (grid, g0, deadline, w_steps, earliest_move, n_units, heuristic, fastest, mv_ptr,
     mv_target, mv_prof, bank, bank_ptr, rest, clear_after) = lat
    heap, e_f, e_state, e_prev, e_move, count = front
    k0 = c * w_steps
    nxt = w * n_units + c + 1
    if (c + 1) * w_steps <= deadline and parent[nxt] == -1 \
            and max(k0 + w_steps, earliest_move) + fastest[w] <= deadline \
            and _clear_from(geo, grid, rest, w, k0, k0 + w_steps):
        e = count[1]
        e_f[e], e_state[e], e_prev[e], e_move[e] = c + 1 + heuristic[w], nxt, state, -1
        count[0] = _heap_push(heap, count[0], e_f, e)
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
            count[0] = _heap_push(heap, count[0], e_f, e)
            count[1] += 1


@numba.njit(cache=True)
def _astar(lat, geo, s0: int, max_expansions: int, batch: int, max_moves: int):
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
    # Each move's arm samples, computed once (a piece is tested at many start
    # steps; 600 of moons-batch2-1006's extend searches 2.8 -> 1.55 s).
    at = np.empty(len(mv_prof) + 1, dtype=np.int64)
    at[0] = 0
    for m in range(len(mv_prof)):
        at[m + 1] = at[m] + bank_ptr[mv_prof[m] + 1] - bank_ptr[mv_prof[m]]
    arms = np.empty((at[-1], 4))
    known = np.zeros(at[-1], dtype=np.bool_)
    parent[s0 * n_units] = -2
    reached = 1
    _push(s0 * n_units, s0, 0, lat, geo, front, parent)
    expansions = 0
    taken = np.empty(batch, dtype=np.int64)
    while count[0] > 0 and expansions < max_expansions:
        size = 0
        while count[0] > 0 and size < batch:
            e = _heap_pop(heap, count[0], e_f)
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
                if state < n_way * n_units and not _clear_from(
                        geo, grid, rest, t, k0 + length - 1, (state % n_units) * w_steps):
                    continue
            parent[state] = e
            reached += 1
            if state >= n_way * n_units:
                return True, _chain(parent, e_prev, e_move, state, n_units, w_steps,
                                    bank_ptr, mv_prof), expansions, reached
            expansions += 1
            _push(state, state // n_units, state % n_units, lat, geo, front, parent)
    return False, np.zeros((0, 3), dtype=np.int64), expansions, reached


@numba.njit(cache=True)
def _chain(parent: np.ndarray, e_prev: np.ndarray, e_move: np.ndarray, end: int,
           n_units: int, w_steps: int, bank_ptr: np.ndarray, mv_prof: np.ndarray
           ) -> np.ndarray:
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
