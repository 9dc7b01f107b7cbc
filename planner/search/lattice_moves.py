"""Lattice moves of the schedule's search: a positioner still in conflict gets a
path of any shape through the space-time lattice (:mod:`planner.search.lattice`), clear
of its neighbours as they are now; else its partners re-plan around it; else the pair
and the neighbours whose motions cross its poses re-plan in turn; else one of the pair
parks while the other passes. Also the tightening that moves late rows earlier."""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from ..model.geometry import (
    forward_kinematics,
    segment_distance,
)
from ..model.scenario import Positioners
from ..workers import Workers, run_all
from .families import LATTICE
from .lattice import (
    LatticePath,
    LatticeSettings,
    Obstacles,
    RestToRest,
    latest_path,
    lattice_values,
    search_path,
)
from .moves import (
    FAR_MM,
    Pick,
    SearchField,
    SearchState,
    apply_pick,
    blockers_of,
    candidate_conflicts,
    pair_index,
    restore_rows,
    snapshot_rows,
)
from .settings import ScheduleSettings

log = logging.getLogger(__name__)


def lattice_moves(fld: SearchField, state: SearchState, start: np.ndarray, goal: np.ndarray,
                  deadline: int, settings: ScheduleSettings, min_steps: np.ndarray, pool: Workers,
                  profiles: dict[int, RestToRest], aside: bool = False) -> int:
    """Lattice paths (:mod:`planner.lattice`) for positioners in conflict, most
    conflicts first: each alone, clear of all its neighbours as they are now;
    where that fails, one that ignores its conflict partners, after which each
    partner (longest move first) gets one clear of everybody; then, for pairs
    still in conflict, the pair and the neighbours whose motions cross its start
    or goal poses (up to ``cluster_size``) re-planned one after another (those not
    yet re-planned count as resting on their starts), in two orders (longest
    move first, and the reverse), and in time's mirror image
    (latest departures; those not yet re-planned rest on their goals); then,
    for pairs still in conflict, park-and-pass moves (either row parks); with
    ``aside``, only the pass-and-step-aside moves instead (see :func:`untangle`).
    A move is kept only if every search in it succeeds. Repeated while conflicts go away.
    From ``settings.batch_min`` positioners in conflict, the searches of positioners
    alone go first in batches of positioners that are not neighbours, each against
    the field as it was before its batch (side by side in ``pool`` where it has
    several workers; the paths are the same either way). ``profiles``: each row's
    rest-to-rest pieces, kept between searches (filled in). Returns the searches run."""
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
        key = search_key(fld, state, i, skip, resting, latest) + (
            tuple(origin), tuple(target), after)
        if key in failed:
            return None
        searches[0] += 1
        obs = obstacles_of(fld, state, i, skip, resting, goal if latest else start)
        if i not in profiles:
            profiles[i] = RestToRest(fld.pos, i, settings.dt_s, settings.limit_margin)
        if latest:
            path = latest_path(fld.pos, i, origin, target, obs, settings.dt_s, deadline,
                               len(state.q), settings.lattice, settings.limit_margin,
                               profiles=profiles[i])
        else:
            path = search_path(fld.pos, i, origin, target, from_step(obs, after),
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
        """Row ``second`` moves to a park pose (:func:`park_poses_of`, nearest
        first, ``park_poses`` of them) while ``first`` rests on its start;
        ``first`` then moves clear of
        everyone (``second`` parked); and ``second`` goes on from its park pose
        to its goal once it has arrived there, clear of ``first``'s new motion.
        It makes the swaps and the sweeps (``first``'s move sweeps over
        ``second``'s start or goal) that a path of one row at a time cannot,
        since each waits for the other. Skipped when ``first`` finds no path
        even ignoring ``second``, or was tried with the pair's neighbours as
        they are."""
        key = ("park", first, second, hash(state.q[:, around_pair(fld, first, second)].tobytes()))
        if key in failed or find(first, skip=np.array([second])) is None:
            return False    # tried as things are, or no path even through row second
        for park in park_poses_of(fld, second, start, goal, settings.park_poses):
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
        take_path(fld, state, i, path)

    def pass_and_step_aside(first: int, second: int) -> bool:
        """Row ``first`` moves clear of everyone with ``second`` resting on its
        start; ``second`` then moves clear of everyone but one neighbour,
        ``blocker`` (each in turn, nearest first), which is then re-planned clear
        of everybody (earliest arrival, else latest departure). It takes the
        third positioner that a pair's own moves cannot (two long alpha sweeps
        whose partners get a path only with one other neighbour out of the way,
        which then gets one around them both)."""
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
            snap = snapshot_rows(state, np.array([second, blocker]))
            if search(second, skip=np.array([blocker])) and (
                    search(blocker) or search(blocker, latest=True)):
                return True
            restore_rows(state, snap)
        return False

    def alone_in_batches() -> None:
        """Each positioner in conflict alone (earliest arrival, else latest
        departure), in batches of positioners that are not neighbours."""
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
            keys = {i: [search_key(fld, state, i, none, none, late) for late in (False, True)]
                    for i in batch}
            rows = [i for i in batch if keys[i][1] not in failed]
            calls = [(fld.pos.subset(np.array([i])), start[i], goal[i],
                      obstacles_of(fld, state, i, none, none, start),
                      obstacles_of(fld, state, i, none, none, goal), settings.dt_s, deadline,
                      len(state.q), settings.lattice, settings.limit_margin, profiles.get(i))
                     for i in rows]
            for i, (path, tries, kept) in zip(rows, run_all(pool, alone_job, calls),
                                              strict=True):
                profiles[i] = kept
                searches[0] += tries
                failed.update(keys[i][:tries] if path is None else keys[i][:tries - 1])
                if path is not None:
                    take(i, path)

    def most_conflicted() -> list[int]:
        conflicted = np.flatnonzero(state.count > 0)
        return [int(i) for i in conflicted[np.argsort(-state.count[conflicted],
                                                      kind="stable")]]

    def attempt(rows: np.ndarray, searches_of) -> bool:
        snap = snapshot_rows(state, rows)
        if all(searches_of()):
            return True
        restore_rows(state, snap)
        return False

    def each_pair(move, rows_of) -> None:
        """``move(first, second)`` on each pair still in conflict, either row
        first, until one clears it; each kept only if it succeeds (the rows
        ``rows_of(first, second)`` restored where it does not)."""
        for a, b in fld.pairs[state.conflict]:
            if state.conflict[pair_index(fld, int(a), int(b))]:
                for first, second in ((int(a), int(b)), (int(b), int(a))):
                    if attempt(rows_of(first, second),
                               lambda f=first, s=second: [move(f, s)]):
                        break

    for _ in range(fld.settings.lattice_rounds):
        before = int(state.count.sum())
        if aside:
            each_pair(pass_and_step_aside,
                      lambda f, s: np.union1d([f, s], fld.neighbours(s)[0]))
        else:
            if int((state.count > 0).sum()) >= settings.batch_min:
                alone_in_batches()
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
                if not state.conflict[pair_index(fld, int(a), int(b))]:
                    continue
                members = blockers_of(fld, state, np.array([a, b]), start, goal)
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


def take_path(fld: SearchField, state: SearchState, i: int, path: LatticePath) -> None:
    """Row i's motion becomes the lattice path ``path``."""
    nb, pid = fld.neighbours(i)
    elbow, tip = forward_kinematics(fld.pos.subset(np.array([i])), path.q[:, None])
    hit, fid = candidate_conflicts(fld, state, i, elbow[None, :, 0], tip[None, :, 0], nb, pid)
    apply_pick(state, i, Pick(path.q, elbow[:, 0], tip[:, 0], hit[0], int(fid[0]), LATTICE,
                           path.end_s), nb, pid)


def tighten_state(fld: SearchField, state: SearchState, start: np.ndarray, goal: np.ndarray,
                  due_s: float, line_s: np.ndarray, settings: ScheduleSettings,
                  profiles: dict[int, RestToRest] | None = None) -> int:
    """The rows out of conflict (and ``tighten_hops`` from it) that end after ``due_s``
    and more than a grid step after their straight move would (line_s (N,) s),
    the latest first
    (``settings.tighten_rows`` of them), each moved to the lattice path
    (``settings.tighten``) that arrives earliest, clear of everyone as they are,
    until one gets none earlier than now. ``profiles``: each row's pieces, as in
    :func:`lattice_moves` (filled in). Returns the rows moved."""
    profiles = {} if profiles is None else profiles
    none = np.zeros(0, dtype=np.int64)
    dt = settings.dt_s
    near = state.count > 0      # rows in conflict, and those near them
    for _ in range(settings.tighten_hops):
        near[fld.pairs[near[fld.pairs].any(axis=1)].ravel()] = True
    late = np.flatnonzero((state.end_s > due_s) & (state.end_s > line_s + dt) & ~near)
    moved = 0
    for i in late[np.argsort(-state.end_s[late], kind="stable")][:settings.tighten_rows]:
        i = int(i)
        if i not in profiles:
            profiles[i] = RestToRest(fld.pos, i, dt, settings.limit_margin)
        path = search_path(fld.pos, i, start[i], goal[i],
                           obstacles_of(fld, state, i, none, none, start), dt,
                           int(np.ceil(state.end_s[i] / dt - 1e-9)) - 1, len(state.q),
                           settings.tighten, settings.limit_margin, profiles=profiles[i])
        if path is None or path.end_s >= state.end_s[i]:
            break       # the makespan is this row's end at least: no use going on
        take_path(fld, state, i, path)
        moved += 1
    return moved


def around_pair(fld: SearchField, a: int, b: int) -> np.ndarray:
    """The neighbours of rows a and b, but a and b."""
    return np.setdiff1d(np.union1d(fld.neighbours(a)[0], fld.neighbours(b)[0]), [a, b])


def from_step(obs: Obstacles, k: int) -> Obstacles:
    """``obs`` with the neighbours' arms out of reach before grid step k."""
    if k <= 0:
        return obs
    elbow, tip = obs.elbow.copy(), obs.tip.copy()
    elbow[:k], tip[:k] = FAR_MM, FAR_MM
    return replace(obs, elbow=elbow, tip=tip)


def park_poses_of(fld: SearchField, i: int, start: np.ndarray, goal: np.ndarray, count: int
                ) -> list[np.ndarray]:
    """Up to ``count`` lattice poses (2,) deg of row i where its arm keeps
    ``park_room_mm`` more than the clearance needed from every neighbour's arm at
    its start and at its goal, the quickest to reach from row i's start first."""
    pos = fld.pos
    lo, hi = pos.joint_range[i, :, 0], pos.joint_range[i, :, 1]
    axes = [lattice_values(lo[j], hi[j], fld.settings.park_step_deg, ()) for j in range(2)]
    poses = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    elbow, tip = forward_kinematics(pos.subset(np.full(len(poses), i)), poses)
    nb, pid = fld.neighbours(i)
    limit = fld.need[pid] + pos.buffer[i] + pos.buffer[nb] + fld.settings.park_room_mm
    clear = np.ones(len(poses), dtype=bool)
    for q in (start, goal):
        e, t = forward_kinematics(pos.subset(nb), q[nb])
        d = segment_distance(elbow[:, None], tip[:, None], e[None], t[None])   # (S, m)
        clear &= (d >= limit[None]).all(axis=1)
    poses = poses[clear]
    time = (np.abs(poses - start[i]) / pos.vmax[i]).max(axis=1)
    return list(poses[np.argsort(time, kind="stable")][:count])


def search_key(fld: SearchField, state: SearchState, i: int, skip: np.ndarray, resting: np.ndarray,
               latest: bool) -> tuple:
    """What a lattice search for row i sees (to skip one that failed before)."""
    nb = fld.neighbours(i)[0]
    return (i, tuple(skip), tuple(resting), latest,
            hash(state.q[:, nb[~np.isin(nb, skip)]].tobytes()))


def alone_job(pos: Positioners, start: np.ndarray, goal: np.ndarray, obs: Obstacles,
              obs_late: Obstacles, dt: float, deadline: int, horizon: int, lattice: LatticeSettings,
              limit_margin: float, profiles: RestToRest | None = None):
    """(path or None, searches run, ``profiles``): the earliest arrival of the one
    positioner in ``pos``, else its latest departure (runs in a worker process).
    ``profiles``: its pieces and lattices (a new one if None), handed back filled
    in for its next search (building a lattice costs more than the search)."""
    profiles = RestToRest(pos, 0, dt, limit_margin) if profiles is None else profiles
    path = search_path(pos, 0, start, goal, obs, dt, deadline, horizon, lattice, limit_margin,
                       profiles=profiles)
    if path is not None:
        return path, 1, profiles
    return latest_path(pos, 0, start, goal, obs_late, dt, deadline, horizon, lattice,
                       limit_margin, profiles=profiles), 2, profiles


def obstacles_of(fld: SearchField, state: SearchState, i: int, skip: np.ndarray,
                 resting: np.ndarray, rest_pose: np.ndarray) -> Obstacles:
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
