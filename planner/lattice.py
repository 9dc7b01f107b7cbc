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
the horizon.

Pieces start at rest on the grid and end at rest, so their samples (and waits
between them) keep the secant velocity and finite-difference acceleration
limits the schedule's own pieces keep.
"""
from __future__ import annotations

import heapq
import itertools
import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from ruckig import Synchronization

from .errors import SettingsError
from .geometry import DEG, point_segment_distance
from .kernels import blocked_poses
from .scenario import Positioners
from .timing import _rest_to_rest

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


class _Piece(NamedTuple):
    """A rest-to-rest piece from pose ``origin`` to pose ``end`` (2,) deg, waypoint
    ``target``: from grid step k0 to arrive, path parameter ``prof`` at the grid
    steps between, exact duration (s)."""

    target: tuple[int, int]
    k0: int
    arrive: int
    origin: np.ndarray
    end: np.ndarray
    prof: np.ndarray
    duration: float

    def samples(self) -> np.ndarray:
        """(arrive - k0 + 1, 2) deg at the grid steps k0..arrive."""
        return self.origin[None] + self.prof[:, None] * (self.end - self.origin)[None]


def lattice_values(lo: float, hi: float, step: float, extra: tuple[float, ...]) -> np.ndarray:
    """Sorted distinct lattice values of one joint in [lo, hi] (deg)."""
    values = np.concatenate([np.arange(lo, hi + 1e-9, step), [hi], extra])
    values = np.unique(np.round(np.clip(values, lo, hi), 9))
    return values[np.concatenate([[True], np.diff(values) > 1e-6])]


class RestToRest:
    """Rest-to-rest profiles of one positioner, by joint deltas (cached): samples
    s (L + 1,) of the path parameter at grid steps, s[L] = 1, and the duration.
    One may serve every search of that positioner on the same grid and limits."""

    def __init__(self, pos: Positioners, i: int, dt: float, limit_margin: float) -> None:
        self.v, self.a, self.j = (lim[i] * limit_margin for lim in (pos.vmax, pos.amax,
                                                                    pos.jmax))
        self.dt = dt
        self.cache: dict[tuple[float, float], tuple[np.ndarray, float]] = {}

    def get(self, deltas: np.ndarray) -> list[tuple[np.ndarray, float]]:
        keys = list(map(tuple, np.round(np.abs(deltas), 6).tolist()))
        new = sorted({k for k in keys if k not in self.cache})
        if new:
            dq = np.maximum(np.array(new), 1e-12)
            scale = lambda lim: (lim[None] / dq).min(axis=1)  # noqa: E731
            tr = _rest_to_rest(np.zeros(len(new)), np.ones(len(new)), scale(self.v),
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
    """(m,) mm^2: the squared midpoint distance under which row i's arm and each
    neighbour's may be too close (half lengths plus the limit)."""
    reach = obs.limit + 0.5 * (pos.l_beta[i] + obs.l_beta)
    return reach * reach


def _blocked(pos: Positioners, i: int, q: np.ndarray, steps: np.ndarray, obs: Obstacles,
             reach2: np.ndarray) -> np.ndarray:
    """(S,) bool: pose q (S, 2) of row i at grid steps (S,) violates a clearance
    (neighbours: :func:`planner.kernels.blocked_poses`, screened by ``reach2``
    from :func:`_screen`; fiducials)."""
    a = (q[:, 0] + pos.alpha_offset[i]) * DEG
    ab = a + q[:, 1] * DEG
    elbow = pos.base[i] + pos.l_alpha[i] * np.column_stack([np.cos(a), np.sin(a)])
    tip = elbow + pos.l_beta[i] * np.column_stack([np.cos(ab), np.sin(ab)])
    if obs.limit.size:
        k = np.minimum(steps, len(obs.elbow) - 1)
        bad = blocked_poses(elbow, tip, k, obs.elbow, obs.tip, obs.limit, reach2)
    else:
        bad = np.zeros(len(q), dtype=bool)
    if obs.fid_limit.size:
        d = point_segment_distance(obs.fid_xy[None], elbow[:, None], tip[:, None])
        bad |= (d < obs.fid_limit[None]).any(axis=1)
    return bad


def search_path(pos: Positioners, i: int, start: np.ndarray, goal: np.ndarray,
                obs: Obstacles, dt: float, deadline: int, horizon: int,
                settings: LatticeSettings | None = None,
                limit_margin: float = 0.995, earliest_move: int = 0,
                profiles: RestToRest | None = None) -> LatticePath | None:
    """Row i's earliest lattice path from ``start`` to ``goal`` (2,) deg, arriving
    by grid step ``deadline`` and clear of ``obs`` until step ``horizon - 1``,
    resting on its start until step ``earliest_move`` at least; ``None`` when the
    search finds none within its budget. ``profiles``: row i's, for dt and
    limit_margin (kept between searches; a new one if not given)."""
    st = settings or LatticeSettings()
    w_steps = st.wait_steps
    lo, hi = pos.joint_range[i, :, 0], pos.joint_range[i, :, 1]
    axes = [lattice_values(lo[j], hi[j], st.step_deg, (start[j], goal[j]))
            for j in range(2)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)         # (A, B, 2)
    n_b = len(axes[1])
    s0, g0 = (tuple(int(np.argmin(np.abs(axes[j] - p[j]))) for j in range(2))
              for p in (start, goal))
    pieces = profiles or RestToRest(pos, i, dt, limit_margin)
    flat = grid.reshape(-1, 2)
    reach2 = _screen(pos, i, obs)
    every_step = np.arange(horizon)
    rest: dict[tuple[int, int], np.ndarray] = {}    # waypoint -> clear at each step (T,)

    def rest_ok(w: tuple[int, int]) -> np.ndarray:
        if w not in rest:
            rest[w] = ~_blocked(pos, i, np.repeat(grid[w][None], horizon, axis=0), every_step,
                                obs, reach2)
        return rest[w]

    # clear_after[t]: the goal pose stays clear from step t to the end.
    clear_after = np.flip(np.logical_and.accumulate(np.flip(rest_ok(g0))))
    if not rest_ok(s0)[0] or not clear_after[:deadline + 1].any():
        return None     # blocked at the start, or the goal is not clear from any time
    d_goal = flat - goal
    to_goal = np.array([d for _, d in pieces.get(d_goal)]).reshape(grid.shape[:2])
    heuristic = np.ceil(to_goal / (dt * w_steps) - 1e-9)
    # Grid steps to the goal, at least: each joint's own time-optimal move (a chain
    # of rest-to-rest pieces is no faster). A state that cannot arrive by the
    # deadline even so is never pushed.
    per_joint = [np.array([d for _, d in pieces.get(d_goal * mask)]) for mask in EYE]
    fastest = np.ceil(np.maximum(*per_joint) / dt - 1e-6).astype(np.int64)
    fastest = fastest.reshape(grid.shape[:2])

    def hopeless(w: tuple[int, int], k: int) -> bool:
        return max(k, earliest_move) + fastest[w] > deadline
    offsets = [(da, db) for da in range(-st.reach, st.reach + 1)
               for db in range(-st.reach, st.reach + 1) if da or db]

    def clear(w: tuple[int, int], k0: int, k1: int) -> bool:
        """Resting on w is clear from step k0 to k1."""
        return bool(rest_ok(w)[min(k0, horizon - 1):min(k1, horizon - 1) + 1].all())

    # Lazy A*: a move is tested only when it comes off the frontier (BATCH at a time,
    # in one clearance test); states are (waypoint, time unit), closed on arrival.
    # Frontier entries: (f, tie, state, previous state, piece or None for a wait).
    parent: dict = {}       # state -> (previous state, piece or None); None at the start
    counter = itertools.count()
    frontier: list = []

    moves: dict = {}    # waypoint -> [(target, profile, duration)], sorted by target

    def moves_from(w: tuple[int, int]) -> list:
        if w not in moves:
            targets = sorted({(w[0] + da, w[1] + db) for da, db in offsets
                              if 0 <= w[0] + da < len(axes[0]) and 0 <= w[1] + db < n_b}
                             | {g0} - {w})
            deltas = grid[tuple(np.array(targets, dtype=np.int64).reshape(-1, 2).T)] - grid[w]
            moves[w] = [(t, prof, duration) for t, (prof, duration)
                        in zip(targets, pieces.get(deltas), strict=True)]
        return moves[w]

    def push(state: tuple, w: tuple[int, int], c: int) -> None:
        k0 = c * w_steps
        if (c + 1) * w_steps <= deadline and (w, c + 1) not in parent \
                and not hopeless(w, k0 + w_steps) and clear(w, k0, k0 + w_steps):
            heapq.heappush(frontier, (c + 1 + heuristic[w], next(counter), (w, c + 1),
                                      state, None))
        if k0 < earliest_move:
            return
        for t, prof, duration in moves_from(w):
            arrive = k0 + len(prof) - 1
            if arrive > deadline:
                continue
            c1 = -(-arrive // w_steps)
            done = t == g0 and clear_after[min(arrive, horizon - 1)]
            if not done and hopeless(t, arrive):
                continue
            nxt = (t, c1, "done") if done else (t, c1)
            if nxt not in parent:
                piece = _Piece(t, k0, arrive, grid[w], grid[t], prof, duration)
                heapq.heappush(frontier, (c1 + (0 if done else heuristic[t]), next(counter),
                                          nxt, state, piece))

    parent[(s0, 0)] = None
    push((s0, 0), s0, 0)
    expansions = 0
    while frontier and expansions < st.max_expansions:
        batch = []
        while frontier and len(batch) < BATCH:
            item = heapq.heappop(frontier)
            if item[2] not in parent:
                batch.append(item)
        ok = [True] * len(batch)
        moving = [k for k, item in enumerate(batch) if item[4] is not None]
        if moving:
            tested = [batch[k][4] for k in moving]
            q = np.concatenate([p.samples() for p in tested])
            steps = np.concatenate([p.k0 + np.arange(len(p.prof)) for p in tested])
            owner = np.repeat(np.arange(len(tested)), [len(p.prof) for p in tested])
            bad = np.bincount(owner, weights=_blocked(pos, i, q, steps, obs, reach2),
                              minlength=len(tested)) > 0
            for k, p, blocked in zip(moving, tested, bad, strict=True):
                nxt = batch[k][2]
                ok[k] = not blocked and (len(nxt) == 3 or clear(p.target, p.arrive,
                                                                nxt[1] * w_steps))
        for item, good in zip(batch, ok, strict=True):     # in frontier order
            state = item[2]
            if not good or state in parent:
                continue
            parent[state] = (item[3], item[4])
            if len(state) == 3:
                return _path(parent, state, start, goal, horizon, dt, expansions)
            expansions += 1
            push(state, state[0], state[1])
    log.debug("row %d: no lattice path (%d expansions, %d states reached)", i, expansions,
              len(parent))
    return None


def _path(parent: dict, end, start: np.ndarray, goal: np.ndarray, horizon: int, dt: float,
          expansions: int) -> LatticePath:
    """Samples (T, 2) of the chain of pieces that ends at state ``end``."""
    chain = []
    node = end
    while parent[node] is not None:
        node, piece = parent[node]
        if piece is not None:
            chain.append(piece)
    chain.reverse()
    q = np.repeat(np.asarray(start, float)[None], horizon, axis=0)
    for piece in chain:
        q[piece.k0:piece.arrive + 1] = piece.samples()
        q[piece.arrive + 1:] = piece.end
    q[-1] = goal
    start_s = chain[0].k0 * dt if chain else 0.0
    end_s = chain[-1].k0 * dt + chain[-1].duration if chain else 0.0
    return LatticePath(q, start_s, end_s, len(chain), expansions)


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
