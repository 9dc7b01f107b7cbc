"""Space-time scheduling: each positioner picks one motion from a small family
(or, where none fits, a lattice path of any shape), timed so that no two capsules
meet; a local search finds the picks.

A motion is a chain of *pieces*, each a Ruckig rest-to-rest profile at the
positioner's own limits (jerk-limited, time-optimal), starting on the grid
``k * dt_s``:

- ``line(d)``: both joints on the straight joint-space line under one time
  scaling, from step d;
- ``alpha_first(d)`` / ``beta_first(d)``: one joint, then the other;
- ``fold(d, w)``: beta folds (to its range maximum, where the arm fits inside
  its own cell) while alpha turns to its goal, then after a wait of w steps beta
  unfolds onto the goal. A positioner without a target folds and comes back.

Every motion ends by the *deadline* (a stretch factor times the lower bound).
The search (:func:`schedule`), per deadline:

1. (first deadline only) a prioritised pass: longest moves first, each picks
   its least-conflicting motion against those already placed;
2. min-conflicts moves: a random positioner in conflict (capsules closer than
   the margin at some grid time) takes the motion with the fewest conflicting
   neighbours (ties: the earliest finish, then at random, seeded);
3. lattice moves (:mod:`planner.lattice`): a positioner still in conflict gets
   a path of any shape through a coarse space-time lattice, clear of all its
   neighbours as they are now (earliest arrival, else latest departure); else
   it ignores its conflict partners and they re-plan around it (they arrive
   first or leave last); else the pair and the neighbours whose motions cross
   its start or goal poses are re-planned one after another; else one of the
   pair parks out of the way while the other passes (park and pass);
4. if conflicts remain, pair moves (two re-picked from their families jointly)
   and cluster moves (six re-picked in turn, in a few orders).

Then the deadline is stretched and the search goes on. Clearances are checked
at the grid samples, which are also the table's knots (the verifier then
checks the motion between knots).

Samples of a rest-to-rest profile (or of rests and profiles back to back) have
secant velocities and finite-difference accelerations within the limits used,
so the table holds the motor limits by construction.
"""
from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from ruckig import Synchronization

from ..model.errors import SettingsError
from ..model.geometry import (
    fiducial_clearance,
    forward_kinematics,
    pair_clearance,
    point_segment_distance,
    segment_distance,
)
from ..model.kernels import closer_any, closer_rows, motion_arms
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners
from ..retime.timing import min_durations, rest_to_rest
from ..workers import Workers
from .lattice import (
    LatticePath,
    LatticeSettings,
    Obstacles,
    RestToRest,
    latest_path,
    lattice_values,
    search_path,
)

log = logging.getLogger(__name__)

#: Alpha offsets (deg) of the detours: unfold beside the goal, then turn onto it.
DETOURS_DEG = (30.0, -30.0, 60.0, -60.0)
#: Joint motion (deg) of the escapes: one joint first moves away from its goal.
ESCAPE_DEG = 20.0
#: Piece kinds, in the order of :class:`Profiles` rows: the straight line, one
#: joint to its goal, beta folding and unfolding; for each detour alpha to goal +
#: offset and back; for each escape (alpha, beta) the move away and the line on.
PIECES = (("line", "alpha", "beta", "fold", "unfold")
          + tuple(f"{w}{d:+g}" for d in DETOURS_DEG for w in ("alpha", "back"))
          + ("escape_alpha", "on_alpha", "escape_beta", "on_beta"))
LINE, ALPHA, BETA, FOLD, UNFOLD = range(5)
#: Rows of each detour's (alpha to goal + offset, back onto the goal).
DETOUR_ROWS = tuple((5 + 2 * k, 6 + 2 * k) for k in range(len(DETOURS_DEG)))
#: Rows of each escape's (move away, line on to the goal).
ESCAPE_ROWS = tuple((5 + 2 * len(DETOURS_DEG) + 2 * k, 6 + 2 * len(DETOURS_DEG) + 2 * k)
                    for k in range(2))
#: Motion families (the first is every positioner's initial pick).
FAMILIES = (("line", "alpha_first", "beta_first", "fold", "fold_first")
            + tuple(f"detour{d:+g}" for d in DETOURS_DEG) + ("escape_alpha", "escape_beta")
            + ("lattice",))
#: Family of a motion found by the lattice search (:mod:`planner.lattice`).
LATTICE = len(FAMILIES) - 1
#: Candidate combinations a pair move examines, at most.
PAIR_LIMIT = 1600
#: Positioners re-planned together by a cluster move, at most, and the orders tried.
CLUSTER_SIZE, CLUSTER_ORDERS = 6, 8
#: Motions a pick looks at first (the earliest finishing).
FIRST_LOOK = 12
#: Pieces that can run at once in one motion.
SLOTS = 4
#: Positioners in conflict from which lattice searches run in worker processes.
PARALLEL_MIN = 8
#: Rounds of lattice searches over the positioners still in conflict, at most.
LATTICE_ROUNDS = 3
#: Rows this many neighbour hops from a row in conflict are not moved earlier
#: (the window refinement works there).
TIGHTEN_HOPS = 1
#: The lattice of the searches that move late rows earlier at the end of a
#: schedule: pieces that may span the whole alpha range, starting every 0.5 s
#: (on sdss5-500-s2, three rows with alpha moves of 320-340 deg ended 3 s after
#: the bound on chains of 60 deg rest-to-rest pieces; they end within 0.3 s of it
#: with these).
TIGHTEN_LATTICE = LatticeSettings(step_deg=30.0, reach=12, wait_steps=5, max_expansions=2000)
#: Lattice spacing (deg) of the park poses of park-and-pass moves, and the room
#: (mm) they keep beyond the clearance needed.
PARK_STEP_DEG, PARK_ROOM_MM = 30.0, 0.5
#: Where a search's obstacles stand while they do not count (mm).
FAR_MM = 1e6
#: Cost of a fiducial conflict, in conflicting neighbours (a fiducial cannot move).
FIDUCIAL_WEIGHT = 100.0


@dataclass(frozen=True)
class ScheduleSettings:
    """dt_s grid (s); margin_mm clearance kept at the samples (pairs that start or
    end closer keep that clearance instead); delay_step_s spacing of start delays;
    max_delays per family (delays spread over the slack); stretch: deadlines as
    multiples of the lower bound, tried in order; sweeps: iterations per stage per
    conflicted positioner; noise: chance of a random pick among non-worse motions;
    seed; limit_margin: fraction of the motor limits used; lattice: settings of
    the lattice search for positioners the families leave in conflict; workers:
    processes that run lattice searches of positioners that are not neighbours
    at once (1: none started); park_poses: park poses a park-and-pass move
    tries per pair and order (0: no such moves); tighten: the lattice of the
    searches that move late rows earlier at the end (see :func:`_tighten`),
    tighten_rows of them at most (0: none); pair_moves: the pair and cluster
    moves after the lattice moves (see :func:`_pair_moves`)."""

    dt_s: float = 0.1
    margin_mm: float = 0.1
    delay_step_s: float = 0.5
    max_delays: int = 16
    stretch: tuple[float, ...] = (1.0, 1.1, 1.2)
    sweeps: int = 3
    noise: float = 0.05
    seed: int = 0
    limit_margin: float = 0.995
    lattice: LatticeSettings = field(default_factory=LatticeSettings)
    workers: int = 2
    park_poses: int = 3
    tighten: LatticeSettings = TIGHTEN_LATTICE
    tighten_rows: int = 20
    pair_moves: bool = True

    def __post_init__(self) -> None:
        for name in ("dt_s", "delay_step_s", "limit_margin"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if self.margin_mm < 0:
            raise SettingsError("margin_mm", self.margin_mm, "must be >= 0")
        if not self.stretch or any(s < 1.0 for s in self.stretch) or \
                list(self.stretch) != sorted(self.stretch):
            raise SettingsError("stretch", self.stretch, "must be increasing factors >= 1")
        if self.park_poses < 0 or self.tighten_rows < 0:
            raise SettingsError("park_poses/tighten_rows", (self.park_poses, self.tighten_rows),
                                "must be >= 0")
        if self.workers < 1:
            raise SettingsError("workers", self.workers, "must be >= 1")
        if self.max_delays < 1 or self.sweeps < 1:
            raise SettingsError("max_delays/sweeps", (self.max_delays, self.sweeps),
                                "must be >= 1")


@dataclass(frozen=True)
class Profiles:
    """Every positioner's pieces (rows of :data:`PIECES`), normalised and sampled:
    s (P, N, L) path parameter in [0, 1] at t = k dt_s after the piece starts (1
    from the last column on), or None: each row sampled when first asked for
    (:meth:`samples`, from ``limits``, the normalised velocity, acceleration and
    jerk limits (P N,) of each piece); steps (P, N) int grid steps after which
    the piece has ended; duration (P, N) s exact; delta (P, N, 2) deg added to
    the joints."""

    dt_s: float
    s: np.ndarray | None
    steps: np.ndarray
    duration: np.ndarray
    delta: np.ndarray
    limits: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    sampled: dict = field(default_factory=dict, repr=False, compare=False)
    motions: dict = field(default_factory=dict, repr=False, compare=False)

    def samples(self, i: int) -> np.ndarray:
        """(P, L_i) row i's pieces sampled as in ``s`` (L_i: until each has ended)."""
        if self.s is not None:
            return self.s[:, i]
        if i not in self.sampled:
            dofs = np.arange(len(self.steps)) * self.steps.shape[1] + i
            moving = self.duration[:, i] > 0
            tr = rest_to_rest(np.zeros(len(dofs)), moving.astype(float),
                               *(lim[dofs] for lim in self.limits), Synchronization.No)
            self.sampled[i] = _sampled(tr, self.steps[:, i], moving, self.dt_s)
        return self.sampled[i]


@dataclass(frozen=True)
class Motions:
    """Candidate motions of one positioner: kind (K, SLOTS) piece rows (-1: none),
    start (K, SLOTS) grid steps, finish (K,) grid steps, family (K,) index into
    :data:`FAMILIES`."""

    kind: np.ndarray
    start: np.ndarray
    finish: np.ndarray
    family: np.ndarray


@dataclass(frozen=True)
class ScheduleResult:
    """converged: no conflicts left; times (T,) s (grid, then the exact makespan);
    q (T, N, 2) deg; family (N,) picks; stretch: the deadline factor reached;
    iterations; conflicts: pairs still in conflict (P, 2 rows)."""

    converged: bool
    times: np.ndarray
    q: np.ndarray
    family: np.ndarray
    stretch: float
    iterations: int
    conflicts: np.ndarray
    #: Where the search stopped (its state and random generator), for ``resume``.
    continuation: object = field(default=None, repr=False, compare=False)


def build_profiles(pos: Positioners, start: np.ndarray, goal: np.ndarray,
                   dt_s: float, limit_margin: float, sample: bool = True) -> Profiles:
    """Ruckig profiles of every piece of every positioner (one Ruckig call);
    unless ``sample``, each row is sampled only when a search first asks for it
    (see :class:`Profiles`: the sampling of every row of a large field takes
    seconds, and a search that goes on from tiles moves few of them)."""
    delta = _piece_deltas(pos, start, goal)                    # (P, N, 2)
    rows = len(delta)
    dq = np.abs(delta).reshape(-1, 2)
    moving = dq > 1e-9
    any_moving = moving.any(axis=1)

    def limit(lim: np.ndarray) -> np.ndarray:
        per_joint = np.where(moving, np.tile(lim, (rows, 1)) * limit_margin
                             / np.where(moving, dq, 1.0), np.inf)
        return np.where(any_moving, per_joint.min(axis=1), 1.0)

    limits = (limit(pos.vmax), limit(pos.amax), limit(pos.jmax))
    tr = rest_to_rest(np.zeros(len(dq)), any_moving.astype(float), *limits,
                       Synchronization.No)
    duration = np.where(any_moving, np.asarray(tr.independent_min_durations), 0.0)
    steps = np.ceil(duration / dt_s - 1e-9).astype(np.int64)
    n = pos.n
    s = _sampled(tr, steps, any_moving, dt_s).reshape(rows, n, -1) if sample else None
    return Profiles(dt_s, s, steps.reshape(rows, n), duration.reshape(rows, n), delta,
                    None if sample else limits)


def _piece_deltas(pos: Positioners, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(P, N, 2) deg: what each piece of :data:`PIECES` adds to the joints."""
    fold_beta = pos.beta_range[:, 1]
    zero = np.zeros(pos.n)

    def alpha(d: np.ndarray) -> np.ndarray:
        return np.column_stack([d, zero])

    def beta(d: np.ndarray) -> np.ndarray:
        return np.column_stack([zero, d])

    lo, hi = pos.alpha_range[:, 0], pos.alpha_range[:, 1]
    pieces = [goal - start, alpha(goal[:, 0] - start[:, 0]), beta(goal[:, 1] - start[:, 1]),
              beta(fold_beta - start[:, 1]), beta(goal[:, 1] - fold_beta)]
    for offset in DETOURS_DEG:
        beside = np.clip(goal[:, 0] + offset, lo, hi)
        pieces += [alpha(beside - start[:, 0]), alpha(goal[:, 0] - beside)]
    for j in range(2):  # escapes: joint j away from its goal first, then the line on
        rng = pos.joint_range[:, j]
        away = np.clip(start[:, j] - ESCAPE_DEG * np.sign(goal[:, j] - start[:, j]),
                       rng[:, 0], rng[:, 1])
        escape = start.copy()
        escape[:, j] = away
        pieces += [escape - start, goal - escape]
    return np.stack(pieces)


def _sampled(tr, steps: np.ndarray, moving: np.ndarray, dt_s: float) -> np.ndarray:
    """(D, L) the path parameters of the D DOFs of Ruckig trajectory ``tr`` (from
    0 to 1 where ``moving``, else resting at 0) at the grid steps, until each
    has ended after ``steps`` (D,) (then at its end)."""
    length = int(steps.max(initial=0)) + 2
    s = np.empty((len(steps), length))                                 # in place
    for k in range(length):
        s[:, k] = tr.at_time(k * dt_s)[0]
    np.clip(s, 0.0, 1.0, out=s)
    np.copyto(s, moving.astype(float)[:, None], where=np.arange(length)[None] >= steps[:, None])
    s[~moving] = 0.0
    return s


def _delays(slack: int, step: int, count: int) -> np.ndarray:
    if slack < 0:
        return np.empty(0, dtype=np.int64)
    grid = np.arange(0, slack + 1, max(step, 1))
    if len(grid) > count:
        grid = np.unique(np.round(np.linspace(0, slack, count)).astype(np.int64))
    return grid


#: Candidate motion sets :func:`motions` keeps per profile (about 5 kB each) before
#: it starts again.
MOTIONS_KEPT = 20000


def motions(prof: Profiles, i: int, deadline: int, settings: ScheduleSettings) -> Motions:
    """Every candidate motion of positioner row i that ends by step ``deadline``
    (kept in ``prof``: a row is picked again and again at the same deadline)."""
    key = (i, deadline, settings.delay_step_s, settings.max_delays)
    kept = prof.motions.get(key)
    if kept is None:
        if len(prof.motions) >= MOTIONS_KEPT:
            prof.motions.clear()
        kept = prof.motions[key] = _motions(prof, i, deadline, settings)
        for a in (kept.kind, kept.start, kept.finish, kept.family):
            a.setflags(write=False)          # shared from now on
    return kept


def _motions(prof: Profiles, i: int, deadline: int, settings: ScheduleSettings) -> Motions:
    n = prof.steps[:, i]
    step = int(round(settings.delay_step_s / prof.dt_s))
    rows: list[tuple[tuple[int, ...], tuple[int, ...], int, int]] = []
    for d in _delays(deadline - n[LINE], step, settings.max_delays):
        rows.append(((LINE,), (d,), d + n[LINE], 0))
    for fam, (a, b) in ((1, (ALPHA, BETA)), (2, (BETA, ALPHA))):
        if n[a] == 0 or n[b] == 0:
            continue  # one joint only: the same as the line
        for d in _delays(deadline - n[a] - n[b], step, settings.max_delays):
            rows.append(((a, b), (d, d + n[a]), d + n[a] + n[b], fam))
    side = max(2, int(np.sqrt(settings.max_delays)))
    # (family, pieces from d with their lags, time they take, pieces after the
    # wait w with their lags)
    staged = [(3, ((FOLD, 0), (ALPHA, 0)), max(n[FOLD], n[ALPHA]), ((UNFOLD, 0),))]
    if n[FOLD] and n[ALPHA]:
        staged.append((4, ((FOLD, 0), (ALPHA, n[FOLD])), n[FOLD] + n[ALPHA], ((UNFOLD, 0),)))
    for k, (out, back) in enumerate(DETOUR_ROWS):
        if n[out] and n[back]:
            staged.append((5 + k, ((FOLD, 0), (out, 0)), max(n[FOLD], n[out]),
                           ((UNFOLD, 0), (back, n[UNFOLD]))))
    for k, (away, on) in enumerate(ESCAPE_ROWS):
        if n[away]:
            staged.append((5 + len(DETOUR_ROWS) + k, ((away, 0),), n[away], ((on, 0),)))
    for fam, first, out, last in staged:
        tail = max(lag + n[row] for row, lag in last)
        pieces = tuple(r for r, _ in first + last)
        slack = deadline - out - tail
        for d in _delays(slack, step, side):
            for w in _delays(slack - d, step, side):
                t_last = d + out + w
                starts = tuple(d + lag for _, lag in first) + tuple(t_last + lag
                                                                     for _, lag in last)
                rows.append((pieces, starts, t_last + tail, fam))
    kind = np.full((len(rows), SLOTS), -1, dtype=np.int64)
    start = np.zeros((len(rows), SLOTS), dtype=np.int64)
    for r, (k, t, _, _) in enumerate(rows):
        kind[r, :len(k)], start[r, :len(t)] = k, t
    return Motions(kind, start, np.array([r[2] for r in rows], dtype=np.int64),
                   np.array([r[3] for r in rows], dtype=np.int64))


def trajectories(prof: Profiles, pos: Positioners, i: int, q0: np.ndarray, m: Motions,
                 t_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidate motions of row i sampled at steps 0..T-1: joints (K, T, 2)
    deg, elbows and tips (K, T, 2) mm (:func:`planner.kernels.motion_arms`)."""
    return motion_arms(prof.samples(i), prof.delta[:, i], np.asarray(q0, float), m.kind,
                       m.start, t_count, pos.joint_range[i, :, 0], pos.joint_range[i, :, 1],
                       pos.base[i], float(pos.alpha_offset[i]), float(pos.l_alpha[i]),
                       float(pos.l_beta[i]))


@dataclass
class _State:
    """The search's working arrays (mutable, private): q, elbow, tip (T, N, 2) of
    the current picks; conflict (P,) per pair; fid (N,) fiducial conflicts;
    count (N,) conflicts per positioner; family (N,); end_s (N,) exact end time
    of the last piece."""

    q: np.ndarray
    elbow: np.ndarray
    tip: np.ndarray
    conflict: np.ndarray
    fid: np.ndarray
    count: np.ndarray
    family: np.ndarray
    end_s: np.ndarray

    def grow(self, t_count: int) -> None:
        extra = t_count - len(self.q)
        if extra > 0:
            for name in ("q", "elbow", "tip"):
                a = getattr(self, name)
                setattr(self, name, np.concatenate([a, np.repeat(a[-1:], extra, axis=0)]))


@dataclass(frozen=True)
class _Field:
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

    def neighbours(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        sl = slice(self.indptr[i], self.indptr[i + 1])
        return self.other[sl], self.pair_id[sl]

    def fiducials_of(self, i: int) -> np.ndarray:
        """Rows of ``fid_pairs`` that involve positioner row i."""
        return np.flatnonzero(self.fid_pairs[:, 0] == i) if len(self.fid_pairs) \
            else np.zeros(0, dtype=np.int64)


def _field(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, start: np.ndarray,
           goal: np.ndarray, margin: float) -> _Field:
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
    return _Field(pos, pairs, need, graph.indptr, graph.indices, pid, fiducials, fid,
                  fid_need)


def _pair_conflicts(fld: _Field, elbow: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """(P,) bool: pairs closer than their need at some sample."""
    out = np.zeros(len(fld.pairs), dtype=bool)
    for t0 in range(0, len(elbow), 32):
        c = pair_clearance(fld.pos, elbow[t0:t0 + 32], tip[t0:t0 + 32], fld.pairs)
        out |= (c < fld.need).any(axis=0)
    return out


def _candidate_conflicts(fld: _Field, st: _State, i: int, elbow: np.ndarray, tip: np.ndarray,
                         nb: np.ndarray, pid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def schedule(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials,
             start: np.ndarray, goal: np.ndarray, lower_bound_s: float,
             settings: ScheduleSettings | None = None,
             resume: ScheduleResult | None = None,
             parts: Sequence[tuple[np.ndarray, ScheduleResult]] = ()) -> ScheduleResult:
    """Schedule every positioner from ``start`` to ``goal`` (N, 2) deg; see the
    module docstring. ``lower_bound_s`` sets the deadlines. ``resume``: a result
    of the same problem and settings but shorter deadlines; the search goes on
    from where it stopped with the deadlines of ``settings`` beyond its stretch
    (the same result as a search run with all of them from the start).
    ``parts``: schedules (rows, result) of disjoint sets of rows covering the
    field, each made with its rows alone (:mod:`planner.tiles`); the search goes
    on from their union (where rows of different parts meet, they were not
    checked against each other) from the longest deadline any part reached."""
    st_ = settings or ScheduleSettings()
    dt = st_.dt_s
    # Only a search from scratch needs every row sampled (for the first picks).
    prof = build_profiles(pos, start, goal, dt, st_.limit_margin,
                          sample=resume is None and not parts)
    fld = _field(pos, graph, fiducials, start, goal, st_.margin_mm)
    first = int(prof.steps[LINE].max(initial=0))
    stretches = st_.stretch
    if resume is not None:
        state, rng = copy.deepcopy(resume.continuation)
        iterations, stretch = resume.iterations, resume.stretch
        stretches = tuple(x for x in stretches if x > resume.stretch)
    elif parts:
        state = _united(fld, [(rows, r.continuation[0]) for rows, r in parts], first + 1)
        rng = np.random.default_rng(st_.seed)
        iterations = sum(r.iterations for _, r in parts)
        stretch = max(r.stretch for _, r in parts)
        stretches = tuple(x for x in stretches if x >= stretch)
    else:
        state = _initial_state(pos, fld, prof, start, goal, first + 1)
        rng = np.random.default_rng(st_.seed)
        iterations, stretch = 0, st_.stretch[0]
    pool = Workers(st_.workers)
    profiles: dict[int, RestToRest] = {}    # row -> its lattice pieces, for every deadline
    try:
        for stretch in stretches:
            deadline = max(first, int(np.ceil(stretch * lower_bound_s / dt - 1e-9)))
            state.grow(deadline + 1)
            if stretch == st_.stretch[0] and not parts:
                _prioritised(fld, prof, state, start, deadline, st_, rng)
                log.debug("after the prioritised pass: %d pairs in conflict",
                          state.conflict.sum())
            iterations += _single_moves(fld, prof, state, start, deadline, st_, rng)
            log.debug("deadline x%.2f: %d pairs after single moves (%d moves)", stretch,
                      state.conflict.sum(), iterations)
            iterations += _lattice_moves(fld, state, start, goal, deadline, st_, prof.steps[LINE],
                                         pool, profiles)
            log.debug("deadline x%.2f: %d pairs after lattice moves", stretch,
                      state.conflict.sum())
            if st_.pair_moves and (state.count > 0).any():
                iterations += _pair_moves(fld, prof, state, start, deadline, st_, rng)
                log.debug("deadline x%.2f: %d pairs after pair moves", stretch,
                          state.conflict.sum())
            if not (state.count > 0).any():
                break
        moved = _tighten(fld, state, start, goal, lower_bound_s, prof.duration[LINE], st_,
                         profiles)
        log.debug("tightened: %d rows end earlier", moved)
    finally:
        pool.close()
    return _result(state, fld, goal, dt, stretch, iterations, rng)


def rested(pos: Positioners, result: ScheduleResult, rows: np.ndarray, pose: np.ndarray
           ) -> ScheduleResult:
    """``result`` with ``rows`` resting on ``pose`` (N, 2) deg throughout, the
    others as they were: a part for :func:`schedule` (``parts``) of the same
    field where those rows start and end on ``pose`` (which must be clear of the
    fiducials). Its conflicts are counted anew there."""
    state = copy.deepcopy(result.continuation[0])
    state.q[:, rows] = pose[rows][None]
    elbow, tip = forward_kinematics(pos.subset(rows), pose[rows])
    state.elbow[:, rows], state.tip[:, rows] = elbow[None], tip[None]
    state.fid[rows], state.family[rows], state.end_s[rows] = 0, FAMILIES.index("line"), 0.0
    return replace(result, converged=False, continuation=(state, result.continuation[1]))


def _pair_moves(fld: _Field, prof: Profiles, state: _State, start: np.ndarray, deadline: int,
                settings: ScheduleSettings, rng: np.random.Generator) -> int:
    """A pair move (else a cluster move) for every pair in conflict; returns the count."""
    moves = 0
    for a, b in rng.permutation(fld.pairs[state.conflict]):
        if state.conflict[_pair_index(fld, int(a), int(b))]:
            if not _pair_move(fld, prof, state, int(a), int(b), start, deadline, settings, rng):
                _cluster_move(fld, prof, state, int(a), int(b), start, deadline, settings, rng)
            moves += 1
    return moves


def _single_moves(fld: _Field, prof: Profiles, state: _State, start: np.ndarray,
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
        pick = _pick(fld, prof, state, i, start, deadline, nb, pid, settings, rng,
                     settings.noise)
        if pick is not None:
            _apply(state, i, pick, nb, pid)
    return budget


def _lattice_moves(fld: _Field, state: _State, start: np.ndarray, goal: np.ndarray,
                   deadline: int, settings: ScheduleSettings, min_steps: np.ndarray,
                   pool: Workers, profiles: dict[int, RestToRest], aside: bool = False) -> int:
    """Lattice paths (:mod:`planner.lattice`) for positioners in conflict, most
    conflicts first: each alone, clear of all its neighbours as they are now;
    where that fails, one that ignores its conflict partners, after which each
    partner (longest move first) gets one clear of everybody; then, for pairs
    still in conflict, the pair and the neighbours whose motions cross its start
    or goal poses (up to CLUSTER_SIZE) re-planned one after another (those not
    yet re-planned count as resting on their starts), in two orders (longest
    move first, and the reverse), and in time's mirror image
    (latest departures; those not yet re-planned rest on their goals); then,
    for pairs still in conflict, park-and-pass moves (either row parks); with
    ``aside``, only the pass-and-step-aside moves instead (see :func:`untangle`).
    A move is kept only if every search in it succeeds. Repeated while conflicts go away.
    With a pool, positioners alone that are not neighbours are searched at once
    first. ``profiles``: each row's rest-to-rest pieces, kept between searches
    (filled in). Returns the searches run."""
    searches = [0]
    failed: set = set()     # searches that found nothing, by what they saw
    none = np.zeros(0, dtype=np.int64)

    def find(i: int, skip: np.ndarray = none, resting: np.ndarray = none,
             latest: bool = False, origin: np.ndarray | None = None,
             target: np.ndarray | None = None, after: int = 0):
        """Row i's lattice path (or None), ignoring rows ``skip``; rows ``resting``
        count as resting throughout on their starts (on their goals if
        ``latest``); ``latest``: the path that leaves last (else the one that
        arrives first); from ``origin`` to ``target`` (default its start and
        goal), leaving ``origin`` no earlier than step ``after`` and clear of the
        neighbours from then on only."""
        origin = start[i] if origin is None else origin
        target = goal[i] if target is None else target
        key = _search_key(fld, state, i, skip, resting, latest) + (
            tuple(origin), tuple(target), after)
        if key in failed:
            return None
        searches[0] += 1
        obs = _obstacles(fld, state, i, skip, resting, goal if latest else start)
        if i not in profiles:
            profiles[i] = RestToRest(fld.pos, i, settings.dt_s, settings.limit_margin)
        if latest:
            path = latest_path(fld.pos, i, origin, target, obs, settings.dt_s, deadline,
                               len(state.q), settings.lattice, settings.limit_margin,
                               profiles=profiles[i])
        else:
            path = search_path(fld.pos, i, origin, target, _from_step(obs, after),
                               settings.dt_s, deadline, len(state.q), settings.lattice,
                               settings.limit_margin, earliest_move=after,
                               profiles=profiles[i])
        if path is None:
            failed.add(key)
        return path

    def search(i: int, skip: np.ndarray = none, resting: np.ndarray = none,
               latest: bool = False) -> bool:
        """:func:`find`'s path for row i, taken if there is one."""
        path = find(i, skip, resting, latest)
        if path is not None:
            take(i, path)
        return path is not None

    def park_and_pass(first: int, second: int) -> bool:
        """Row ``second`` moves to a park pose (:func:`_park_poses`, nearest
        first, ``park_poses`` of them) while ``first`` rests on its start;
        ``first`` then moves clear of
        everyone (``second`` parked); and ``second`` goes on from its park pose
        to its goal once it has arrived there, clear of ``first``'s new motion.
        It makes the swaps and the sweeps (``first``'s move sweeps over
        ``second``'s start or goal) that a path of one row at a time cannot,
        since each waits for the other. Skipped when ``first`` finds no path
        even ignoring ``second``, or was tried with the pair's neighbours as
        they are."""
        key = ("park", first, second, hash(state.q[:, _around(fld, first, second)].tobytes()))
        if key in failed or find(first, skip=np.array([second])) is None:
            return False    # tried as things are, or no path even through row second
        for park in _park_poses(fld, second, start, goal, settings.park_poses):
            to_park = find(second, resting=np.array([first]), target=park)
            if to_park is None:
                continue
            take(second, to_park)
            passing = find(first)
            if passing is None:
                continue
            take(first, passing)
            moving = np.flatnonzero((to_park.q != park[None]).any(axis=1))
            parked = int(moving[-1]) + 1 if len(moving) else 0
            on = find(second, origin=park, after=parked)
            if on is None:
                continue
            q = np.concatenate([to_park.q[:parked], on.q[parked:]])
            take(second, LatticePath(q, to_park.start_s, on.end_s,
                                     to_park.pieces + on.pieces, 0))
            log.debug("park and pass: row %d parks at %s while row %d passes", second,
                      np.round(park, 1).tolist(), first)
            return True
        failed.add(key)
        return False

    def take(i: int, path) -> None:
        _take_path(fld, state, i, path)

    def pass_and_step_aside(first: int, second: int) -> bool:
        """Row ``first`` moves clear of everyone with ``second`` resting on its
        start; ``second`` then moves clear of everyone but one neighbour,
        ``blocker`` (each in turn, nearest first), which is then re-planned clear
        of everybody (earliest arrival, else latest departure). It takes the
        third positioner that a pair's own moves cannot: on SDSS-V 500 seed 1,
        two positioners sweeping alpha by 345 deg left two pairs in conflict at
        every deadline and every search seed; each of their partners got a path
        only with one other neighbour out of the way, and that neighbour then got
        one around them both."""
        path = find(first, resting=np.array([second]))
        if path is None:
            return False
        take(first, path)
        if search(second):
            return True
        nb = fld.neighbours(second)[0]
        dist = np.hypot(*(fld.pos.base[nb] - fld.pos.base[second]).T)
        for blocker in nb[np.argsort(dist, kind="stable")]:
            blocker = int(blocker)
            if blocker == first:
                continue
            snap = _snapshot(state, np.array([second, blocker]))
            if search(second, skip=np.array([blocker])) and (
                    search(blocker) or search(blocker, latest=True)):
                return True
            _restore(state, snap)
        return False

    def alone_in_parallel() -> None:
        """Each positioner in conflict alone (earliest arrival, else latest
        departure), positioners that are not neighbours searched at once."""
        tried: set = set()
        while True:
            todo = [i for i in most_conflicted() if i not in tried]
            batch, taken = [], np.zeros(fld.pos.n, dtype=bool)
            for i in todo:      # a greedy independent set, in order
                if not taken[i]:
                    batch.append(i)
                    taken[i] = True
                    taken[fld.neighbours(i)[0]] = True
            if not batch:
                return
            tried.update(batch)
            keys = {i: [_search_key(fld, state, i, none, none, late) for late in (False, True)]
                    for i in batch}
            jobs = [(i, pool.submit(_alone_job, fld.pos.subset(np.array([i])), start[i],
                                    goal[i], _obstacles(fld, state, i, none, none, start),
                                    _obstacles(fld, state, i, none, none, goal),
                                    settings.dt_s, deadline, len(state.q), settings.lattice,
                                    settings.limit_margin, profiles.get(i)))
                    for i in batch if keys[i][1] not in failed]
            for i, job in jobs:
                path, tries, profiles[i] = job.result()
                searches[0] += tries
                failed.update(keys[i][:tries] if path is None else keys[i][:tries - 1])
                if path is not None:
                    take(i, path)

    def most_conflicted() -> list[int]:
        conflicted = np.flatnonzero(state.count > 0)
        return [int(i) for i in conflicted[np.argsort(-state.count[conflicted],
                                                      kind="stable")]]

    def attempt(rows: np.ndarray, searches_of) -> bool:
        snap = _snapshot(state, rows)
        if all(searches_of()):
            return True
        _restore(state, snap)
        return False

    def each_pair(move, rows_of) -> None:
        """``move(first, second)`` on each pair still in conflict, either row
        first, until one clears it; each kept only if it succeeds (the rows
        ``rows_of(first, second)`` restored where it does not)."""
        for a, b in fld.pairs[state.conflict]:
            if state.conflict[_pair_index(fld, int(a), int(b))]:
                for first, second in ((int(a), int(b)), (int(b), int(a))):
                    if attempt(rows_of(first, second),
                               lambda f=first, s=second: [move(f, s)]):
                        break

    for _ in range(LATTICE_ROUNDS):
        before = int(state.count.sum())
        if aside:
            each_pair(pass_and_step_aside,
                      lambda f, s: np.union1d([f, s], fld.neighbours(s)[0]))
        else:
            if pool.parallel(int((state.count > 0).sum()), PARALLEL_MIN):
                alone_in_parallel()
            for i in most_conflicted():
                if state.count[i] > 0 and not search(i):
                    search(i, latest=True)
            for i in most_conflicted():
                if state.count[i] > 0:
                    nb, pid = fld.neighbours(i)
                    partners = nb[state.conflict[pid]]
                    partners = partners[np.argsort(-min_steps[partners], kind="stable")]
                    for late in (False, True):  # the partners arrive first, or leave last
                        if attempt(np.concatenate([[i], partners]),
                                   lambda i=i, p=partners, x=late: (
                                       search(i, p, latest=not x) if j == i
                                       else search(int(j), latest=x) for j in [i, *p])):
                            break
            for a, b in fld.pairs[state.conflict]:
                if not state.conflict[_pair_index(fld, int(a), int(b))]:
                    continue
                members = _blockers(fld, state, np.array([a, b]), start, goal)
                longest = members[np.argsort(-min_steps[members], kind="stable")]
                for order, late in ((longest, False), (longest[::-1], False), (longest, True)):
                    if attempt(members, lambda order=order, late=late: (
                            search(int(j), resting=order[k + 1:], latest=late)
                            for k, j in enumerate(order))):
                        break
            if settings.park_poses:
                each_pair(park_and_pass, lambda f, s: np.array([f, s]))
        if int(state.count.sum()) in (0, before):
            break
    return searches[0]


def untangle(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials,
             start: np.ndarray, goal: np.ndarray, lower_bound_s: float,
             result: ScheduleResult, settings: ScheduleSettings | None = None
             ) -> ScheduleResult:
    """``result`` (a schedule of these arguments that left pairs in conflict) with
    pass-and-step-aside moves tried on those pairs at its last deadline: one row
    of the pair moves with the other resting on its start, then the other moves
    with one of its neighbours out of the way, which is then re-planned around
    them both (a lattice path each, clear of everybody). A last resort before the
    window refinement, not one of the search's own moves: in the search it
    changed where the search went (SDSS-V 500 seed 2 at x1.1: one pair left
    either way, the plan 1.012x in 7 s -> 1.083x in 31 s), and a schedule that
    goes on from ``result`` (``resume``) is the same as one run from the start."""
    st_ = settings or ScheduleSettings()
    state, rng = copy.deepcopy(result.continuation)
    fld = _field(pos, graph, fiducials, start, goal, st_.margin_mm)
    deadline = len(state.q) - 1         # the search's grid ends on its last deadline
    profiles: dict[int, RestToRest] = {}
    searches = _lattice_moves(fld, state, start, goal, deadline, st_,
                              np.zeros(pos.n, dtype=np.int64), Workers(1), profiles, aside=True)
    if st_.tighten_rows:
        _tighten(fld, state, start, goal, lower_bound_s,
                 min_durations(pos, start, goal) / st_.limit_margin, st_, profiles)
    return _result(state, fld, goal, st_.dt_s, result.stretch, result.iterations + searches, rng)


def _take_path(fld: _Field, state: _State, i: int, path: LatticePath) -> None:
    """Row i's motion becomes the lattice path ``path``."""
    nb, pid = fld.neighbours(i)
    elbow, tip = forward_kinematics(fld.pos.subset(np.array([i])), path.q[:, None])
    hit, fid = _candidate_conflicts(fld, state, i, elbow[None, :, 0], tip[None, :, 0], nb, pid)
    _apply(state, i, _Pick(path.q, elbow[:, 0], tip[:, 0], hit[0], int(fid[0]), LATTICE,
                           path.end_s), nb, pid)


def _tighten(fld: _Field, state: _State, start: np.ndarray, goal: np.ndarray, due_s: float,
             line_s: np.ndarray, settings: ScheduleSettings,
             profiles: dict[int, RestToRest] | None = None) -> int:
    """The rows out of conflict (and TIGHTEN_HOPS from it) that end after ``due_s``
    and more than a grid step after their straight move would (line_s (N,) s),
    the latest first
    (``settings.tighten_rows`` of them), each moved to the lattice path
    (``settings.tighten``) that arrives earliest, clear of everyone as they are,
    until one gets none earlier than now. ``profiles``: each row's pieces, as in
    :func:`_lattice_moves` (filled in). Returns the rows moved."""
    profiles = {} if profiles is None else profiles
    none = np.zeros(0, dtype=np.int64)
    dt = settings.dt_s
    near = state.count > 0      # rows in conflict, and those TIGHTEN_HOPS from them
    for _ in range(TIGHTEN_HOPS):
        near[fld.pairs[near[fld.pairs].any(axis=1)].ravel()] = True
    late = np.flatnonzero((state.end_s > due_s) & (state.end_s > line_s + dt) & ~near)
    moved = 0
    for i in late[np.argsort(-state.end_s[late], kind="stable")][:settings.tighten_rows]:
        i = int(i)
        if i not in profiles:
            profiles[i] = RestToRest(fld.pos, i, dt, settings.limit_margin)
        path = search_path(fld.pos, i, start[i], goal[i],
                           _obstacles(fld, state, i, none, none, start), dt,
                           int(np.ceil(state.end_s[i] / dt - 1e-9)) - 1, len(state.q),
                           settings.tighten, settings.limit_margin, profiles=profiles[i])
        if path is None or path.end_s >= state.end_s[i]:
            break       # the makespan is this row's end at least: no use going on
        _take_path(fld, state, i, path)
        moved += 1
    return moved


def tighten(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, start: np.ndarray,
            goal: np.ndarray, q: np.ndarray, due_s: float, settings: ScheduleSettings
            ) -> tuple[np.ndarray, int]:
    """Grid q (T, N, 2) deg on the schedule's steps from ``start`` to ``goal``,
    clear (a schedule whose conflicts were refined away), with its late rows moved
    earlier as :func:`_tighten` does (none is in conflict now: that is where the
    rows next to the refined windows get their turn) and, where some moved, the
    knots after everybody has arrived dropped; and the rows moved."""
    fld = _field(pos, graph, fiducials, start, goal, settings.margin_mm)
    elbow, tip = forward_kinematics(pos, q)
    moving = (np.abs(q - q[-1:]) > 1e-9).any(axis=2)                     # (T, N)
    last = len(q) - np.argmax(moving[::-1], axis=0)                      # after the last move
    end_s = np.where(moving.any(axis=0), last * settings.dt_s, 0.0)
    zeros = np.zeros(pos.n, dtype=np.int64)
    state = _State(q.copy(), elbow, tip, np.zeros(len(fld.pairs), dtype=bool), zeros.copy(),
                   zeros.copy(), zeros.copy(), end_s)
    line_s = min_durations(pos, start, goal) / settings.limit_margin
    moved = _tighten(fld, state, start, goal, due_s, line_s, settings)
    if not moved:
        return state.q, 0
    still = np.abs(state.q - state.q[-1:]).max(axis=(1, 2)) <= 1e-9
    k = len(q) - int(np.argmin(still[::-1]))    # the first knot of the rest at the end
    return state.q[:k + 1], moved


def _around(fld: _Field, a: int, b: int) -> np.ndarray:
    """The neighbours of rows a and b, but a and b."""
    return np.setdiff1d(np.union1d(fld.neighbours(a)[0], fld.neighbours(b)[0]), [a, b])


def _from_step(obs: Obstacles, k: int) -> Obstacles:
    """``obs`` with the neighbours' arms out of reach before grid step k."""
    if k <= 0:
        return obs
    elbow, tip = obs.elbow.copy(), obs.tip.copy()
    elbow[:k], tip[:k] = FAR_MM, FAR_MM
    return replace(obs, elbow=elbow, tip=tip)


def _park_poses(fld: _Field, i: int, start: np.ndarray, goal: np.ndarray, count: int
                ) -> list[np.ndarray]:
    """Up to ``count`` lattice poses (2,) deg of row i where its arm keeps
    PARK_ROOM_MM more than the clearance needed from every neighbour's arm at
    its start and at its goal, the quickest to reach from row i's start first."""
    pos = fld.pos
    lo, hi = pos.joint_range[i, :, 0], pos.joint_range[i, :, 1]
    axes = [lattice_values(lo[j], hi[j], PARK_STEP_DEG, ()) for j in range(2)]
    poses = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    elbow, tip = forward_kinematics(pos.subset(np.full(len(poses), i)), poses)
    nb, pid = fld.neighbours(i)
    limit = fld.need[pid] + pos.buffer[i] + pos.buffer[nb] + PARK_ROOM_MM
    clear = np.ones(len(poses), dtype=bool)
    for q in (start, goal):
        e, t = forward_kinematics(pos.subset(nb), q[nb])
        d = segment_distance(elbow[:, None], tip[:, None], e[None], t[None])   # (S, m)
        clear &= (d >= limit[None]).all(axis=1)
    poses = poses[clear]
    time = (np.abs(poses - start[i]) / pos.vmax[i]).max(axis=1)
    return list(poses[np.argsort(time, kind="stable")][:count])


def _search_key(fld: _Field, state: _State, i: int, skip: np.ndarray, resting: np.ndarray,
                latest: bool) -> tuple:
    """What a lattice search for row i sees (to skip one that failed before)."""
    nb = fld.neighbours(i)[0]
    return (i, tuple(skip), tuple(resting), latest,
            hash(state.q[:, nb[~np.isin(nb, skip)]].tobytes()))


def _alone_job(pos: Positioners, start: np.ndarray, goal: np.ndarray, obs: Obstacles,
               obs_late: Obstacles, dt: float, deadline: int, horizon: int,
               lattice: LatticeSettings, limit_margin: float,
               profiles: RestToRest | None = None):
    """(path or None, searches run, ``profiles``): the earliest arrival of the one
    positioner in ``pos``, else its latest departure (runs in a worker process).
    ``profiles``: its pieces and lattices (a new one if None), handed back filled
    in for its next search: built afresh, a lattice took 10-20 ms of a search's
    15-25 (moons-batch2-1006's fold to its goals), the search itself 4 ms."""
    profiles = RestToRest(pos, 0, dt, limit_margin) if profiles is None else profiles
    path = search_path(pos, 0, start, goal, obs, dt, deadline, horizon, lattice, limit_margin,
                       profiles=profiles)
    if path is not None:
        return path, 1, profiles
    return latest_path(pos, 0, start, goal, obs_late, dt, deadline, horizon, lattice,
                       limit_margin, profiles=profiles), 2, profiles


def _obstacles(fld: _Field, state: _State, i: int, skip: np.ndarray, resting: np.ndarray,
               rest_pose: np.ndarray) -> Obstacles:
    """Row i's neighbours' arms (but those of rows ``skip``) as they are now, and
    fiducials, with the clearance each needs (the same tests as the search's
    conflicts); rows ``resting`` instead rest on ``rest_pose`` (N, 2) throughout."""
    pos = fld.pos
    nb, pid = fld.neighbours(i)
    keep = ~np.isin(nb, skip)
    nb, pid = nb[keep], pid[keep]
    elbow, tip = state.elbow[:, nb], state.tip[:, nb]
    cols = np.flatnonzero(np.isin(nb, resting))
    if len(cols):
        e0, t0 = forward_kinematics(pos.subset(nb[cols]), rest_pose[nb[cols]])
        elbow, tip = elbow.copy(), tip.copy()
        elbow[:, cols], tip[:, cols] = e0[None], t0[None]
    mine = fld.fiducials_of(i)
    f = fld.fid_pairs[mine, 1]
    return Obstacles(elbow, tip,
                     fld.need[pid] + pos.buffer[i] + pos.buffer[nb], pos.l_beta[nb],
                     fld.fiducials.xy[f].reshape(-1, 2),
                     fld.fid_need[mine] + pos.buffer[i] + fld.fiducials.radius[f])


def _initial_state(pos: Positioners, fld: _Field, prof: Profiles, start: np.ndarray,
                   goal: np.ndarray, t_count: int) -> _State:
    idx = np.minimum(np.arange(t_count), prof.s.shape[2] - 1)
    q = start[None] + prof.s[LINE][:, idx].T[..., None] * prof.delta[LINE][None]
    q = np.clip(q, pos.joint_range[None, :, :, 0], pos.joint_range[None, :, :, 1])
    elbow, tip = forward_kinematics(pos, q)
    conflict = _pair_conflicts(fld, elbow, tip)
    fid = np.zeros(pos.n, dtype=np.int64)
    if len(fld.fid_pairs):
        c = fiducial_clearance(pos, elbow, tip, fld.fiducials.xy, fld.fiducials.radius,
                               fld.fid_pairs)                            # (T, F)
        np.add.at(fid, fld.fid_pairs[:, 0], (c < fld.fid_need).any(axis=0).astype(np.int64))
    count = fid + np.bincount(fld.pairs[conflict].ravel(), minlength=pos.n)
    return _State(q, elbow, tip, conflict, fid, count, np.zeros(pos.n, dtype=np.int64),
                  prof.duration[LINE].copy())


@dataclass(frozen=True)
class _Pick:
    """One positioner's chosen motion: arms (T, 2) sampled, its conflicts with
    neighbours (m,) bool and fiducials, family and exact end time."""

    q: np.ndarray
    elbow: np.ndarray
    tip: np.ndarray
    hit: np.ndarray
    fid: int
    family: int
    end_s: float


def _evaluate(fld: _Field, prof: Profiles, state: _State, i: int, start: np.ndarray,
              m: Motions, nb: np.ndarray, pid: np.ndarray):
    """Samples (K, T, 2) of row i's motions ``m``, their arms, and their conflicts
    with neighbours ``nb`` (K, m) and with fiducials (K,)."""
    pos = fld.pos
    q, elbow, tip = trajectories(prof, pos, i, start[i], m, len(state.q))
    hit, fid = _candidate_conflicts(fld, state, i, elbow, tip, nb, pid)
    return q, elbow, tip, hit, fid


def _take(m: Motions, idx: np.ndarray) -> Motions:
    return Motions(m.kind[idx], m.start[idx], m.finish[idx], m.family[idx])


def _pick(fld: _Field, prof: Profiles, state: _State, i: int, start: np.ndarray,
          deadline: int, nb: np.ndarray, pid: np.ndarray, settings: ScheduleSettings,
          rng: np.random.Generator, noise: float) -> _Pick | None:
    """Row i's least-conflicting motion against neighbours ``nb`` as they are now
    (ties: earliest finish, then at random; with chance ``noise`` a random one
    no worse than its current conflicts). The FIRST_LOOK earliest-finishing
    motions are looked at first: if one is free of conflicts, so is the answer."""
    every = motions(prof, i, deadline, settings)
    if not len(every.kind):
        return None
    noisy = rng.random() < noise
    order = np.argsort(every.finish, kind="stable")
    for idx in ([order] if noisy or len(order) <= FIRST_LOOK
                else [order[:FIRST_LOOK], order]):
        m = _take(every, idx)
        q, elbow, tip, hit, fid = _evaluate(fld, prof, state, i, start, m, nb, pid)
        conflicts = hit.sum(axis=1) + FIDUCIAL_WEIGHT * fid
        if conflicts.min() == 0 or len(idx) == len(order):
            break
    cost = conflicts + 1e-3 * m.finish / max(deadline, 1)
    pool = np.flatnonzero(conflicts <= state.count[i]) if noisy else []
    if len(pool):
        best = int(pool[rng.integers(len(pool))])
    else:
        ties = np.flatnonzero(cost <= cost.min() + 1e-12)
        best = int(ties[rng.integers(len(ties))])
    return _pick_of(prof, m, best, i, q, elbow, tip, hit[best], fid[best])


def _pick_of(prof: Profiles, m: Motions, k: int, i: int, q: np.ndarray, elbow: np.ndarray,
             tip: np.ndarray, hit: np.ndarray, fid: int) -> _Pick:
    """Motion k of row i's candidates (samples q, elbow, tip (K, T, 2)) as a pick
    with its conflicts ``hit`` (m,) and ``fid``."""
    used = m.kind[k] >= 0
    end_s = float(np.max(m.start[k][used] * prof.dt_s + prof.duration[m.kind[k][used], i],
                         initial=0.0))
    return _Pick(q[k], elbow[k], tip[k], hit, int(fid), int(m.family[k]), end_s)


def _apply(state: _State, i: int, pick: _Pick, nb: np.ndarray, pid: np.ndarray) -> None:
    """Make ``pick`` row i's motion and update the conflict counts."""
    state.q[:, i], state.elbow[:, i], state.tip[:, i] = pick.q, pick.elbow, pick.tip
    state.family[i], state.end_s[i] = pick.family, pick.end_s
    _set_conflicts(state, i, pick.hit, pick.fid, nb, pid)


def _set_conflicts(state: _State, i: int, hit: np.ndarray, fid: int, nb: np.ndarray,
                   pid: np.ndarray) -> None:
    """Row i's conflicts with neighbours ``nb`` (pairs ``pid``) are now ``hit``
    (m,) bool, and ``fid`` with fiducials: update pairs and counts."""
    old = state.conflict[pid]
    state.conflict[pid] = hit
    np.add.at(state.count, nb, hit.astype(np.int64) - old.astype(np.int64))
    state.fid[i] = fid
    state.count[i] = int(hit.sum()) + fid


def _candidates(fld: _Field, prof: Profiles, state: _State, i: int, start: np.ndarray,
                deadline: int, settings: ScheduleSettings, skip: int
                ) -> tuple[Motions, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row i's motions, their samples (K, T, 2), arms, and their conflicts (K,)
    with every neighbour but row ``skip`` and with fiducials."""
    m = motions(prof, i, deadline, settings)
    nb, pid = fld.neighbours(i)
    keep = nb != skip
    q, elbow, tip, hit, fid = _evaluate(fld, prof, state, i, start, m, nb[keep], pid[keep])
    return m, q, elbow, tip, hit.sum(axis=1) + FIDUCIAL_WEIGHT * fid


def _pair_move(fld: _Field, prof: Profiles, state: _State, a: int, b: int,
               start: np.ndarray, deadline: int, settings: ScheduleSettings,
               rng: np.random.Generator) -> bool:
    """Re-pick rows a and b together (the others as they are): the combination
    with the fewest conflicts in all (ties: earliest finish, then at random),
    among each side's motions within one conflict of its best against the
    others. Returns whether the pair's conflict went away."""
    sides = [_candidates(fld, prof, state, i, start, deadline, settings, j)
             for i, j in ((a, b), (b, a))]
    (ma, _, ea, ta, ca), (mb, _, eb, tb, cb) = sides
    ka, kb = (np.flatnonzero(c <= c.min() + 1) for c in (ca, cb))
    side = int(np.sqrt(PAIR_LIMIT))
    if len(ka) * len(kb) > PAIR_LIMIT:  # the least conflicting, earliest finishing
        ka = ka[np.lexsort((ma.finish[ka], ca[ka]))[:side]]
        kb = kb[np.lexsort((mb.finish[kb], cb[kb]))[:side]]
    p = _pair_index(fld, a, b)
    limit = fld.need[p] + fld.pos.buffer[a] + fld.pos.buffer[b]
    ok = ~_closer(ea[ka], ta[ka], eb[kb], tb[kb], 0.5 * (fld.pos.l_beta[a]
                                                         + fld.pos.l_beta[b]), limit)
    finish = np.maximum(ma.finish[ka][:, None], mb.finish[kb][None])
    cost = ca[ka][:, None] + cb[kb][None] + (~ok) + 1e-3 * finish / max(deadline, 1)
    ties = np.argwhere(cost <= cost.min() + 1e-12)
    x, y = ties[rng.integers(len(ties))]
    for i, k, (m, q, e, t, _) in ((a, ka[x], sides[0]), (b, kb[y], sides[1])):
        nb, pid = fld.neighbours(i)
        hit, fid = _candidate_conflicts(fld, state, i, e[k:k + 1], t[k:k + 1], nb, pid)
        _apply(state, i, _pick_of(prof, m, k, i, q, e, t, hit[0], fid[0]), nb, pid)
    return not state.conflict[p]


def _cluster_move(fld: _Field, prof: Profiles, state: _State, a: int, b: int,
                  start: np.ndarray, deadline: int, settings: ScheduleSettings,
                  rng: np.random.Generator) -> bool:
    """Re-plan a conflicting pair and the positioners around it (up to
    CLUSTER_SIZE, nearest first) one after another, in a few orders, with
    everyone else fixed; keep the first order that leaves the cluster free of
    conflicts, else the least conflicting one if better than before."""
    pos = fld.pos
    members = _cluster(fld, a, b)
    before = _snapshot(state, members)
    best = (int(state.count[members].sum()), before)
    for attempt in range(CLUSTER_ORDERS):
        order = members if attempt == 0 else (
            members[[1, 0, *range(2, len(members))]] if attempt == 1
            else rng.permutation(members))
        placed = np.ones(pos.n, dtype=bool)
        placed[members] = False
        _place(fld, prof, state, order, placed, start, deadline, settings, rng)
        for i in members:
            _refresh(fld, state, int(i))
        total = int(state.count[members].sum())
        if total < best[0]:
            best = (total, _snapshot(state, members))
        if total == 0:
            return True
        _restore(state, before)
    _restore(state, best[1])
    return best[0] == 0


def _blockers(fld: _Field, state: _State, rows: np.ndarray, start: np.ndarray,
              goal: np.ndarray) -> np.ndarray:
    """``rows`` and the neighbours whose current motions cross their start or goal
    poses (nearest first), CLUSTER_SIZE in all: who is in the way of what."""
    pos = fld.pos
    found = []
    for i in rows:
        nb, pid = fld.neighbours(int(i))
        limit = fld.need[pid] + pos.buffer[i] + pos.buffer[nb]
        e, t = forward_kinematics(pos.subset(np.array([i])), np.stack([start[i], goal[i]]))
        d = segment_distance(e[None], t[None], state.elbow[:, nb, None], state.tip[:, nb, None])
        found.append(nb[(d < limit[None, :, None]).any(axis=(0, 2))])
    return _with_nearest(fld, rows, np.concatenate(found))


def _cluster(fld: _Field, a: int, b: int) -> np.ndarray:
    """Rows a, b and their neighbours nearest the pair's centre, CLUSTER_SIZE in all."""
    return _with_nearest(fld, np.array([a, b]),
                         np.union1d(fld.neighbours(a)[0], fld.neighbours(b)[0]))


def _with_nearest(fld: _Field, rows: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """``rows`` and the ``candidates`` (not in rows) nearest their centre,
    CLUSTER_SIZE in all."""
    pos = fld.pos
    others = np.setdiff1d(candidates, rows)
    centre = pos.base[rows].mean(axis=0)
    others = others[np.argsort(np.linalg.norm(pos.base[others] - centre, axis=1),
                               kind="stable")][:max(CLUSTER_SIZE - len(rows), 0)]
    return np.concatenate([rows, others]).astype(np.int64)


def _refresh(fld: _Field, state: _State, i: int) -> None:
    """Recount row i's conflicts with all its neighbours as they are now."""
    nb, pid = fld.neighbours(i)
    hit, fid = _candidate_conflicts(fld, state, i, state.elbow[None, :, i],
                                    state.tip[None, :, i], nb, pid)
    _set_conflicts(state, i, hit[0], int(fid[0]), nb, pid)


def _snapshot(state: _State, rows: np.ndarray) -> dict:
    return {"rows": rows, "conflict": state.conflict.copy(), "count": state.count.copy(),
            **{k: getattr(state, k)[:, rows].copy() for k in ("q", "elbow", "tip")},
            **{k: getattr(state, k)[rows].copy() for k in ("fid", "family", "end_s")}}


def _restore(state: _State, snap: dict) -> None:
    rows = snap["rows"]
    state.conflict[:], state.count[:] = snap["conflict"], snap["count"]
    for k in ("q", "elbow", "tip"):
        getattr(state, k)[:, rows] = snap[k]
    for k in ("fid", "family", "end_s"):
        getattr(state, k)[rows] = snap[k]


def _pair_index(fld: _Field, a: int, b: int) -> int:
    nb, pid = fld.neighbours(a)
    return int(pid[np.flatnonzero(nb == b)[0]])


def _closer(ea: np.ndarray, ta: np.ndarray, eb: np.ndarray, tb: np.ndarray,
            half: np.ndarray | float, limit: np.ndarray | float) -> np.ndarray:
    """(A, B) bool: arm a (elbow ea, tip ta (A, T, 2)) comes closer than limit[b]
    mm to arm b (eb, tb (B, T, 2)) at some sample; half[b]: the two arms' mean
    length (see :func:`planner.kernels.closer_any`)."""
    half = np.broadcast_to(np.asarray(half, dtype=float), len(eb))
    limit = np.broadcast_to(np.asarray(limit, dtype=float), len(eb))
    return closer_any(ea, ta, eb, tb, half, limit)


def _prioritised(fld: _Field, prof: Profiles, state: _State, start: np.ndarray,
                 deadline: int, settings: ScheduleSettings, rng: np.random.Generator) -> None:
    """First pass: longest moves first, each against those already placed."""
    order = np.argsort(-prof.duration[LINE], kind="stable")
    _place(fld, prof, state, order, np.zeros(fld.pos.n, dtype=bool), start, deadline,
           settings, rng)
    _recount(fld, state)


def _place(fld: _Field, prof: Profiles, state: _State, order: np.ndarray,
           placed: np.ndarray, start: np.ndarray, deadline: int,
           settings: ScheduleSettings, rng: np.random.Generator) -> None:
    """Prioritised planning: rows in ``order`` pick their best motion against the
    neighbours already ``placed`` (updated in place), ignoring the others."""
    for i in order:
        nb, pid = fld.neighbours(int(i))
        keep = placed[nb]
        pick = _pick(fld, prof, state, int(i), start, deadline, nb[keep], pid[keep],
                     settings, rng, 0.0)
        if pick is not None:
            _apply(state, int(i), pick, nb[keep], pid[keep])
        placed[i] = True


def _united(fld: _Field, parts: Sequence[tuple[np.ndarray, _State]], t_count: int) -> _State:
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
    state = _State(arrays["q"], arrays["elbow"], arrays["tip"],
                   np.zeros(len(fld.pairs), dtype=bool), fid, np.zeros(n, dtype=np.int64),
                   family, end_s)
    _recount(fld, state)
    return state


def _recount(fld: _Field, state: _State) -> None:
    state.conflict[:] = _pair_conflicts(fld, state.elbow, state.tip)
    state.count[:] = state.fid + np.bincount(fld.pairs[state.conflict].ravel(),
                                             minlength=fld.pos.n)


def _result(state: _State, fld: _Field, goal: np.ndarray, dt: float, stretch: float,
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
