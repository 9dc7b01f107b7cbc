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
from dataclasses import replace

import numpy as np

from ..model.geometry import (
    forward_kinematics,
)
from ..model.motion import min_durations
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners
from ..workers import Workers
from .families import FAMILIES, LINE, build_profiles
from .lattice import (
    RestToRest,
)
from .lattice_moves import lattice_moves, tighten_state
from .moves import (
    SearchState,
    initial_state,
    pair_and_cluster_moves,
    prioritised_pass,
    result_of,
    search_field,
    single_moves,
    united_state,
)
from .settings import ScheduleResult, ScheduleSettings

log = logging.getLogger(__name__)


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
    fld = search_field(pos, graph, fiducials, start, goal, st_)
    first = int(prof.steps[LINE].max(initial=0))
    stretches = st_.stretch
    if resume is not None:
        state, rng = copy.deepcopy(resume.resumable())
        iterations, stretch = resume.iterations, resume.stretch
        stretches = tuple(x for x in stretches if x > resume.stretch)
    elif parts:
        state = united_state(fld, [(rows, r.resumable()[0]) for rows, r in parts], first + 1)
        rng = np.random.default_rng(st_.seed)
        iterations = sum(r.iterations for _, r in parts)
        stretch = max(r.stretch for _, r in parts)
        stretches = tuple(x for x in stretches if x >= stretch)
    else:
        state = initial_state(pos, fld, prof, start, goal, first + 1)
        rng = np.random.default_rng(st_.seed)
        iterations, stretch = 0, st_.stretch[0]
    pool = Workers(st_.workers)
    profiles: dict[int, RestToRest] = {}    # row -> its lattice pieces, for every deadline
    try:
        for stretch in stretches:
            deadline = max(first, int(np.ceil(stretch * lower_bound_s / dt - 1e-9)))
            state.grow(deadline + 1)
            if stretch == st_.stretch[0] and not parts:
                prioritised_pass(fld, prof, state, start, deadline, st_, rng)
                log.debug("after the prioritised pass: %d pairs in conflict",
                          state.conflict.sum())
            iterations += single_moves(fld, prof, state, start, deadline, st_, rng)
            log.debug("deadline x%.2f: %d pairs after single moves (%d moves)", stretch,
                      state.conflict.sum(), iterations)
            iterations += lattice_moves(fld, state, start, goal, deadline, st_, prof.steps[LINE],
                                         pool, profiles)
            log.debug("deadline x%.2f: %d pairs after lattice moves", stretch,
                      state.conflict.sum())
            if st_.pair_moves and (state.count > 0).any():
                iterations += pair_and_cluster_moves(fld, prof, state, start, deadline, st_, rng)
                log.debug("deadline x%.2f: %d pairs after pair moves", stretch,
                          state.conflict.sum())
            if not (state.count > 0).any():
                break
        moved = tighten_state(fld, state, start, goal, lower_bound_s, prof.duration[LINE], st_,
                         profiles)
        log.debug("tightened: %d rows end earlier", moved)
    finally:
        pool.close()
    return result_of(state, fld, goal, dt, stretch, iterations, rng)


def rested(pos: Positioners, result: ScheduleResult, rows: np.ndarray, pose: np.ndarray
           ) -> ScheduleResult:
    """``result`` with ``rows`` resting on ``pose`` (N, 2) deg throughout, the
    others as they were: a part for :func:`schedule` (``parts``) of the same
    field where those rows start and end on ``pose`` (which must be clear of the
    fiducials). Its conflicts are counted anew there."""
    state = copy.deepcopy(result.resumable()[0])
    state.q[:, rows] = pose[rows][None]
    elbow, tip = forward_kinematics(pos.subset(rows), pose[rows])
    state.elbow[:, rows], state.tip[:, rows] = elbow[None], tip[None]
    state.fid[rows], state.family[rows], state.end_s[rows] = 0, FAMILIES.index("line"), 0.0
    return replace(result, converged=False, continuation=(state, result.resumable()[1]))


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
    would change where the search goes, and a schedule that
    goes on from ``result`` (``resume``) is the same as one run from the start."""
    st_ = settings or ScheduleSettings()
    state, rng = copy.deepcopy(result.resumable())
    fld = search_field(pos, graph, fiducials, start, goal, st_)
    deadline = len(state.q) - 1         # the search's grid ends on its last deadline
    profiles: dict[int, RestToRest] = {}
    searches = lattice_moves(fld, state, start, goal, deadline, st_,
                              np.zeros(pos.n, dtype=np.int64), Workers(1), profiles, aside=True)
    if st_.tighten_rows:
        tighten_state(fld, state, start, goal, lower_bound_s,
                 min_durations(pos, start, goal) / st_.limit_margin, st_, profiles)
    return result_of(state, fld, goal, st_.dt_s, result.stretch, result.iterations + searches, rng)


def tighten(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, start: np.ndarray,
            goal: np.ndarray, q: np.ndarray, due_s: float, settings: ScheduleSettings
            ) -> tuple[np.ndarray, int]:
    """Grid q (T, N, 2) deg on the schedule's steps from ``start`` to ``goal``,
    clear (a schedule whose conflicts were refined away), with its late rows moved
    earlier as :func:`tighten_state` does (none is in conflict now: that is where the
    rows next to the refined windows get their turn) and, where some moved, the
    knots after everybody has arrived dropped; and the rows moved."""
    fld = search_field(pos, graph, fiducials, start, goal, settings)
    elbow, tip = forward_kinematics(pos, q)
    moving = (np.abs(q - q[-1:]) > 1e-9).any(axis=2)                     # (T, N)
    last = len(q) - np.argmax(moving[::-1], axis=0)                      # after the last move
    end_s = np.where(moving.any(axis=0), last * settings.dt_s, 0.0)
    zeros = np.zeros(pos.n, dtype=np.int64)
    state = SearchState(q.copy(), elbow, tip, np.zeros(len(fld.pairs), dtype=bool), zeros.copy(),
                   zeros.copy(), zeros.copy(), end_s)
    line_s = min_durations(pos, start, goal) / settings.limit_margin
    moved = tighten_state(fld, state, start, goal, due_s, line_s, settings)
    if not moved:
        return state.q, 0
    still = np.abs(state.q - state.q[-1:]).max(axis=(1, 2)) <= 1e-9
    k = len(q) - int(np.argmin(still[::-1]))    # the first knot of the rest at the end
    return state.q[:k + 1], moved
