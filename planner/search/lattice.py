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
from ..model.motion import rest_to_rest
from ..model.scenario import Positioners
from .lattice_kernels import astar, rest_clear, rest_row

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

    Lazy A* (compiled: :func:`astar`): a move is tested only when it comes off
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
    if not rest_clear(geo, grid, rest, s0, 0) or not clear_after[:deadline + 1].any():
        return None     # blocked at the start, or the goal is not clear from any time
    moves = lat.moves
    search = (grid, lat.g0, int(deadline), int(st.wait_steps), int(earliest_move),
              int(deadline) // st.wait_steps + 2, lat.heuristic, lat.fastest, moves.ptr,
              moves.target, moves.profile, moves.bank, moves.bank_ptr, rest, clear_after)
    found, chain, expansions, reached = astar(search, geo, s0, st.max_expansions, BATCH,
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
    axes = (lattice_values(lo[0], hi[0], st.step_deg, (start[0], goal[0])),
            lattice_values(lo[1], hi[1], st.step_deg, (start[1], goal[1])))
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
    """What :func:`pose_slack` needs of row i and its obstacles: (base x, y,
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
