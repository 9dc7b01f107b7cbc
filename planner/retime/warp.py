"""Per-positioner retiming of a planned grid: every positioner keeps its path, but
moves as early as its own limits and the neighbours it could touch allow.

A grid (K knots shared by every positioner) times everybody with one clock: each
interval lasts as long as its slowest mover needs, so positioners that wait on
each other somewhere make everyone wait everywhere (a staged plan's grid can
last twice its longest single path). Here each positioner's grid intervals are its *segments*,
scheduled as soon as possible in the grid's order, subject to:

- its own order: segment k after segment k - 1;
- for each neighbour pair and two moving segments (i's k, j's k') within
  ``window_knots`` of each other whose arms could come within ``margin_mm`` of
  each other (3 samples of each segment, less the most an arm point moves
  between them): kept in the grid's order (k < k': j's starts after i's ends),
  or, for k == k', moved together (same start, same duration);
- segments further apart than ``window_knots``: in the grid's order (for pairs
  whose arms' boxes over the whole grid are not clear of each other).

Any two segments of a pair that overlap in time are then either moved together
as in the grid, or clear of each other by ``margin_mm``; a positioner resting
between its segments rests on a pose the grid had it on at that point of its
order. So the retimed motion is clear wherever the grid was (and the
verification checks it all again). Each positioner's path is its own, so its
clearance to the fiducials is the grid's.

Segment durations are whole ``tick_s`` ticks (so that the table's knot times,
united, are few), at least what the velocity limits need; where a
positioner's finite-difference acceleration (its own knots, with its waits)
breaks a limit, the faster of the two segments at that knot is lengthened
(by a fraction of the excess, ``growth_power``) and the schedule is made again,
until none does (``rounds``).
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np

from ..io.export import DECIMALS, CommandTable
from ..model.errors import SettingsError
from ..model.geometry import DEG, forward_kinematics
from ..model.kernels import segment_distance_xy
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners


@dataclass(frozen=True)
class WarpSettings:
    """active: whether ``planner plan`` retimes its best grid; min_ratio: only a
    plan over this many times the lower bound is retimed; window_knots: the
    grid knots either side within which segment pairs are checked (beyond, their
    order is kept); margin_mm: clearance demanded beyond the buffers of segment
    pairs that may overlap in time; tick_s: the time quantum of the segments;
    rounds: acceleration repair rounds at most;
    limit_margin: fraction of the velocity and acceleration limits used;
    rest_ends: whether motions start and end at rest (see below); growth_power: a
    segment next to a knot that breaks an acceleration limit by the ratio r is
    lengthened by r ** growth_power per round (less than the square root, which
    would clear that knot if both segments grew, takes more rounds, each
    stretching no more than the knots need)."""

    active: bool = True
    #: Plans within 1% of the bound (``direct`` is within the limit margin of it)
    #: are left as they are; above, the retiming is tried and kept where shorter.
    min_ratio: float = 1.01
    window_knots: int = 160
    margin_mm: float = 0.2
    #: Every segment's duration is rounded up to whole ticks, so a positioner
    #: that moves in hundreds of segments loses up to a tick on each: the tick
    #: is fine (1 ms), and the verifier samples each pair at its own knot times.
    tick_s: float = 0.001
    rounds: int = 1000
    limit_margin: float = 0.995
    #: The spec's finite-difference accelerations have no knot before t = 0 or
    #: after the makespan, so a retimed positioner could start (or stop) at full
    #: speed, faster than Ruckig's time from rest to rest. Its first and last segments are checked
    #: as if it rested that long before and after.
    rest_ends: bool = True
    growth_power: float = 0.25

    def __post_init__(self) -> None:
        if self.window_knots < 1 or self.rounds < 1:
            raise SettingsError("warp window_knots/rounds", (self.window_knots, self.rounds),
                                "must be >= 1")
        if not (self.tick_s > 0 and self.margin_mm >= 0 and 0 < self.limit_margin <= 1):
            raise SettingsError("warp tick_s/margin_mm/limit_margin",
                                (self.tick_s, self.margin_mm, self.limit_margin),
                                "need tick_s > 0, margin_mm >= 0, 0 < limit_margin <= 1")


@dataclass(frozen=True)
class WarpProblem:
    """What the retiming keeps: the grid q (K, N, 2) deg; moving (K-1, N) bool,
    the segments that move; ticks (K-1, N) int, their shortest durations at the
    velocity limits; ``after`` (E, 4) int rows (k, i, j, k'): i's segment k
    starts after j's segment k' ends (k' < k); ``together`` (S, 3) int rows (k, i,
    j): the two segments k move together; ``ordered`` (Q, 2) int pairs whose
    segments further than ``window`` knots apart keep the grid's order."""

    q: np.ndarray
    moving: np.ndarray
    ticks: np.ndarray
    after: np.ndarray
    together: np.ndarray
    ordered: np.ndarray
    window: int
    tick_s: float


@dataclass(frozen=True)
class WarpResult:
    """converged: the acceleration repair ended within its rounds; table: the
    retimed motion (each positioner's knots where its segments begin after a
    wait and end, and at the makespan); makespan_s; rounds used."""

    converged: bool
    table: CommandTable
    makespan_s: float
    rounds: int


def build_warp(pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
               settings: WarpSettings | None = None, threads: int = 1) -> WarpProblem:
    """The retiming problem of grid q (K, N, 2) deg (see the module docstring).
    Each segment starts at the velocity limits, whatever the grid's interval
    there (each is rounded up to a tick on its own). The pairs' constraints are
    found in ``threads`` threads (the same problem with any number). The knots
    are taken at the command table's decimals (DECIMALS), so that the retimed
    table is the one written: a segment of a few 1 ms ticks turns the file's
    rounding of its knots (5e-7 deg) into finite-difference accelerations of about 1 deg/s^2."""
    st = settings or WarpSettings()
    q = np.round(q, DECIMALS)
    k_count, n = q.shape[:2]
    dq = np.abs(np.diff(q, axis=0))                                  # (K-1, N, 2)
    moving = np.asarray((dq > 1e-9).any(axis=2))
    need = (dq / (pos.vmax * st.limit_margin)[None]).max(axis=2)
    ticks = np.where(moving, np.maximum(np.ceil(need / st.tick_s - 1e-9), 1), 0).astype(np.int64)
    samples = np.empty((2 * k_count - 1, n, 2))
    samples[0::2], samples[1::2] = q, 0.5 * (q[1:] + q[:-1])
    elbow, tip = forward_kinematics(pos, samples)
    # The most any arm point moves within a quarter of a segment (the furthest
    # from one of its three samples).
    travel = 0.25 * (dq[..., 0] * (pos.l_alpha + pos.l_beta)[None]
                     + dq[..., 1] * pos.l_beta[None]) * DEG
    pairs = graph.pairs.astype(np.int64)
    reach = pos.buffer + 0.5 * st.margin_mm
    k1 = len(moving)
    # What every chunk of pairs reads: each arm's boxes over blocks of segments
    # and over the whole grid, and its largest travel in a segment.
    boxes = _block_boxes(elbow, tip, k1, BOX_BLOCK)
    segment_boxes = _block_boxes(elbow, tip, k1, 1)                # (K-1, N, 4)
    everywhere = _block_boxes(elbow, tip, k1, max(k1, 1))[0]        # (N, 4)
    tmax = travel.max(axis=0, initial=0.0)                          # (N,)
    chunks = np.array_split(np.arange(len(pairs)), max(1, threads) * PAIR_CHUNKS)
    with ThreadPoolExecutor(max(1, threads)) as pool:     # the kernel releases the GIL
        parts = list(pool.map(lambda rows: _constraints(
            elbow, tip, pairs[rows], reach, travel, moving, st.window_knots, boxes,
            segment_boxes, everywhere, tmax), chunks))
    after, together, ordered = (np.concatenate([part[c] for part in parts]) for c in range(3))
    return WarpProblem(q, moving, ticks, after, together, pairs[ordered], st.window_knots,
                       st.tick_s)


#: Chunks of the pairs per thread in :func:`build_warp` (neighbouring pairs cost
#: alike, so a few chunks even the threads out; they are joined in pair order,
#: so the constraints are those of one chunk).
PAIR_CHUNKS = 4
#: Segments per box of an arm's motion in :func:`_constraints`' search.
BOX_BLOCK = 8



def solve_warp(pos: Positioners, problem: WarpProblem, settings: WarpSettings | None = None,
               limit_s: float = np.inf) -> WarpResult:
    """The earliest schedule of ``problem``'s segments within the acceleration
    limits (repaired in rounds), as a table. The repair only lengthens segments,
    so the makespan only grows: it stops (not converged) once that reaches
    ``limit_s``."""
    st = settings or WarpSettings()
    pb = problem
    ticks = pb.ticks.copy()
    after = pb.after[np.argsort(pb.after[:, 0], kind="stable")]
    together = pb.together[np.argsort(pb.together[:, 0], kind="stable")]
    k1 = len(ticks)
    a_ptr = np.searchsorted(after[:, 0], np.arange(k1 + 1))
    s_ptr = np.searchsorted(together[:, 0], np.arange(k1 + 1))
    dq = np.diff(pb.q, axis=0)
    amax = pos.amax * st.limit_margin * pb.tick_s ** 2        # deg per tick^2
    grow = np.zeros(ticks.shape)
    converged, rounds = False, 0
    while rounds < st.rounds:
        rounds += 1
        begin, end = _asap(pb.moving, ticks, after, a_ptr, together, s_ptr, pb.ordered,
                           pb.window)
        if not accel_excess(pb.moving, begin, end, dq, amax, grow, st.rest_ends):
            converged = True
            break
        if end[-1].max(initial=0) * pb.tick_s >= limit_s:
            break
        _grown(ticks, grow, begin, end, st.growth_power)
    table = _table(pos.ids, pb.q, pb.moving, begin, end, pb.tick_s)
    return WarpResult(converged, table, table.makespan_s, rounds)


def warp(pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
         settings: WarpSettings | None = None, limit_s: float = np.inf, threads: int = 1
         ) -> WarpResult:
    """Grid q (K, N, 2) deg retimed per positioner (:func:`build_warp` in
    ``threads`` threads, then :func:`solve_warp`)."""
    return solve_warp(pos, build_warp(pos, graph, q, settings, threads), settings, limit_s)


@numba.njit(cache=True)
def _box(elbow: np.ndarray, tip: np.ndarray, i: int, s0: int, s1: int) -> tuple:
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for s in range(s0, s1):
        for p in (elbow[s, i], tip[s, i]):
            x0, x1 = min(x0, p[0]), max(x1, p[0])
            y0, y1 = min(y0, p[1]), max(y1, p[1])
    return x0, y0, x1, y1


@numba.njit(cache=True)
def _box_gap(a: tuple, b: tuple) -> float:
    dx = max(0.0, max(a[0] - b[2], b[0] - a[2]))
    dy = max(0.0, max(a[1] - b[3], b[1] - a[3]))
    return np.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True)
def _close(elbow: np.ndarray, tip: np.ndarray, i: int, k: int, j: int, kk: int,
           limit: float) -> bool:
    """Whether segments k of i and kk of j come within ``limit`` mm at their samples."""
    for a in range(2 * k, 2 * k + 3):
        for b in range(2 * kk, 2 * kk + 3):
            if segment_distance_xy(elbow[a, i, 0], elbow[a, i, 1], tip[a, i, 0], tip[a, i, 1],
                                   elbow[b, j, 0], elbow[b, j, 1], tip[b, j, 0],
                                   tip[b, j, 1]) < limit:
                return True
    return False


@numba.njit(cache=True)
def _blocks_near(boxes: np.ndarray, a: int, b: int, limit: float, back: int) -> np.ndarray:
    """(B,) bool: whether a's box over each block of segments is within ``limit``
    of b's over that block or any of the ``back`` blocks before it."""
    count = boxes.shape[0]
    out = np.zeros(count, dtype=np.bool_)
    for c in range(count):
        ba = boxes[c, a]
        for cc in range(c, max(-1, c - back - 1), -1):
            bb = boxes[cc, b]
            if _box_gap((ba[0], ba[1], ba[2], ba[3]), (bb[0], bb[1], bb[2], bb[3])) < limit:
                out[c] = True
                break
    return out


@numba.njit(cache=True, inline="always")
def _near(elbow: np.ndarray, tip: np.ndarray, segment_boxes: np.ndarray, box: tuple, i: int,
          k: int, j: int, kk: int, limit: float) -> bool:
    """:func:`_close`, after the boxes of the two segments (``box`` is i's)."""
    bb = segment_boxes[kk, j]
    if _box_gap(box, (bb[0], bb[1], bb[2], bb[3])) >= limit:
        return False
    return _close(elbow, tip, i, k, j, kk, limit)


@numba.njit(cache=True)
def _block_boxes(elbow: np.ndarray, tip: np.ndarray, k1: int, block: int) -> np.ndarray:
    """(B, N, 4) boxes (x0, y0, x1, y1) of each positioner's arm over blocks of
    ``block`` segments."""
    count = (k1 + block - 1) // block
    out = np.empty((count, elbow.shape[1], 4))
    for c in range(count):
        s0, s1 = 2 * c * block, min(2 * k1 + 1, 2 * (c + 1) * block + 1)
        for i in range(elbow.shape[1]):
            out[c, i, 0], out[c, i, 1], out[c, i, 2], out[c, i, 3] = _box(elbow, tip, i, s0, s1)
    return out


@numba.njit(cache=True, nogil=True)
def _constraints(elbow: np.ndarray, tip: np.ndarray, pairs: np.ndarray, reach: np.ndarray,
                 travel: np.ndarray, moving: np.ndarray, window: int, boxes: np.ndarray,
                 segment_boxes: np.ndarray, everywhere: np.ndarray, tmax: np.ndarray):
    """``after`` (E, 4), ``together`` (S, 3) and the mask (P,) of pairs whose
    segments beyond the window keep their order (see :class:`WarpProblem`).
    ``reach`` (N,) mm: buffer plus half the margin; ``boxes`` (B, N, 4) each
    arm's boxes over BOX_BLOCK segments, ``segment_boxes`` (K-1, N, 4) over each
    segment (which no two samples closer than a limit can be that far apart),
    ``everywhere`` (N, 4) over the whole grid, ``tmax`` (N,) mm its largest
    ``travel``. Of the segments of j before
    i's segment k that come near it, only the latest is kept (the others end
    before it)."""
    k1 = moving.shape[0]
    block = BOX_BLOCK
    reach_back = window // block + 1        # the blocks back that a window can reach
    after = np.empty((1024, 4), dtype=np.int64)
    together = np.empty((1024, 3), dtype=np.int64)
    ne = ns = 0
    ordered = np.zeros(len(pairs), dtype=np.bool_)
    for p in range(len(pairs)):
        i, j = pairs[p, 0], pairs[p, 1]
        base = reach[i] + reach[j]
        whole = base + tmax[i] + tmax[j]
        wi, wj = everywhere[i], everywhere[j]
        if _box_gap((wi[0], wi[1], wi[2], wi[3]), (wj[0], wj[1], wj[2], wj[3])) >= whole:
            continue        # never near each other: no order kept at all
        ordered[p] = True
        near_ij = _blocks_near(boxes, i, j, whole, reach_back)
        near_ji = _blocks_near(boxes, j, i, whole, reach_back)
        for k in range(k1):
            for (a, b) in ((i, j), (j, i)):
                if not moving[k, a]:
                    continue
                near = near_ij[k // block] if a == i else near_ji[k // block]
                box = (segment_boxes[k, a, 0], segment_boxes[k, a, 1], segment_boxes[k, a, 2],
                       segment_boxes[k, a, 3])
                if (a < b and moving[k, b]
                        and _near(elbow, tip, segment_boxes, box, a, k, b, k,
                                  base + travel[k, a] + travel[k, b])):
                    if ns == len(together):
                        together = np.concatenate((together, np.empty_like(together)))
                    together[ns, 0], together[ns, 1], together[ns, 2] = k, a, b
                    ns += 1
                kk, lo = k - 1, max(0, k - window)
                while near and kk >= lo:    # b's latest segment before k that comes near
                    c = kk // block
                    bb = boxes[c, b]
                    if _box_gap(box, (bb[0], bb[1], bb[2], bb[3])) >= whole:
                        kk = c * block - 1
                        continue
                    if moving[kk, b] and _near(elbow, tip, segment_boxes, box, a, k, b, kk,
                                               base + travel[k, a] + travel[kk, b]):
                        if ne == len(after):
                            after = np.concatenate((after, np.empty_like(after)))
                        after[ne, 0], after[ne, 1], after[ne, 2], after[ne, 3] = k, a, b, kk
                        ne += 1
                        break
                    kk -= 1
    return after[:ne].copy(), together[:ns].copy(), ordered


@numba.njit(cache=True)
def _find(parent: np.ndarray, x: int) -> int:
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True)
def _asap(moving: np.ndarray, ticks: np.ndarray, after: np.ndarray, a_ptr: np.ndarray,
          together: np.ndarray, s_ptr: np.ndarray, ordered: np.ndarray, window: int
          ) -> tuple[np.ndarray, np.ndarray]:
    """end (K, N) int ticks: when each positioner has ended its segments up to
    k - 1 (end[0] = 0); begin (K-1, N): when its segment k begins (where it
    moves); scheduled as early as the constraints allow."""
    k1, n = moving.shape
    end = np.zeros((k1 + 1, n), dtype=np.int64)
    begin = np.zeros((k1, n), dtype=np.int64)
    start = np.zeros(n, dtype=np.int64)
    parent = np.arange(n)
    gstart = np.zeros(n, dtype=np.int64)
    gdur = np.zeros(n, dtype=np.int64)
    for k in range(k1):
        for i in range(n):
            start[i] = end[k, i]
        if k - window >= 1:         # segments before k - window: in the grid's order
            for p in range(len(ordered)):
                i, j = ordered[p, 0], ordered[p, 1]
                start[i] = max(start[i], end[k - window, j])
                start[j] = max(start[j], end[k - window, i])
        for e in range(a_ptr[k], a_ptr[k + 1]):
            i, j, kk = after[e, 1], after[e, 2], after[e, 3]
            start[i] = max(start[i], end[kk + 1, j])
        for s in range(s_ptr[k], s_ptr[k + 1]):
            a, b = _find(parent, together[s, 1]), _find(parent, together[s, 2])
            if a != b:
                parent[b] = a
        for i in range(n):
            if moving[k, i]:
                r = _find(parent, i)
                gstart[r] = max(gstart[r], start[i])
                gdur[r] = max(gdur[r], ticks[k, i])
        for i in range(n):
            if moving[k, i]:
                r = _find(parent, i)
                begin[k, i] = gstart[r]
                end[k + 1, i] = gstart[r] + gdur[r]
            else:
                end[k + 1, i] = end[k, i]
        for s in range(s_ptr[k], s_ptr[k + 1]):     # undo the groups
            for x in (together[s, 1], together[s, 2]):
                parent[x] = x
        for i in range(n):
            gstart[i] = 0
            gdur[i] = 0
    return begin, end


@numba.njit(cache=True)
def accel_excess(moving: np.ndarray, begin: np.ndarray, end: np.ndarray, dq: np.ndarray,
                  amax: np.ndarray, grow: np.ndarray, rest_ends: bool = True) -> bool:
    """``grow`` (K-1, N), zeros on entry: for each moving segment next to a knot
    of its positioner that breaks an acceleration limit (amax (N, 2)
    deg/tick^2; its own knots, waits included), the excess ratio; whether there
    is any. With ``rest_ends``, a motion that starts at t = 0 or ends at the
    makespan is checked as if it had rested as long as its first (last)
    segment before (after) it. Segment by segment for all positioners at once
    (the arrays' order)."""
    k1, n = moving.shape
    makespan = end[k1].max()
    hp = np.zeros(n, dtype=np.int64)        # the interval before each one's last knot,
    vpa = np.zeros(n)                       # its velocities,
    vpb = np.zeros(n)
    segp = np.full(n, -1, dtype=np.int64)   # its segment (-1: a wait),
    t = np.zeros(n, dtype=np.int64)         # and that knot's time
    hit = False
    for k in range(k1):
        for i in range(n):
            if not moving[k, i]:
                continue
            s = begin[k, i]
            if s > t[i]:       # a wait before this segment
                if hp[i] > 0:
                    hit |= _check(grow, segp[i], -1, hp[i], s - t[i], vpa[i], vpb[i], 0.0,
                                  0.0, amax, i)
                hp[i], vpa[i], vpb[i], segp[i] = s - t[i], 0.0, 0.0, -1
            h = end[k + 1, i] - s
            va, vb = dq[k, i, 0] / h, dq[k, i, 1] / h
            if hp[i] > 0:
                hit |= _check(grow, segp[i], k, hp[i], h, vpa[i], vpb[i], va, vb, amax, i)
            elif rest_ends:     # it starts at t = 0
                hit |= _check(grow, -1, k, h, h, 0.0, 0.0, va, vb, amax, i)
            hp[i], vpa[i], vpb[i], segp[i], t[i] = h, va, vb, k, end[k + 1, i]
    for i in range(n):
        if t[i] < makespan and hp[i] > 0:     # it rests at the end
            hit |= _check(grow, segp[i], -1, hp[i], makespan - t[i], vpa[i], vpb[i], 0.0, 0.0,
                          amax, i)
        elif rest_ends and hp[i] > 0:         # it ends at the makespan
            hit |= _check(grow, segp[i], -1, hp[i], hp[i], vpa[i], vpb[i], 0.0, 0.0, amax, i)
    return hit


@numba.njit(cache=True)
def _grown(ticks: np.ndarray, grow: np.ndarray, begin: np.ndarray, end: np.ndarray,
           power: float) -> None:
    """Segments with an excess ratio r in ``grow`` lengthened in ``ticks`` (in
    place) to at least their duration as scheduled times r ** power (a segment
    moved with others lasts as long as they); ``grow`` zeroed again."""
    k1, n = ticks.shape
    for k in range(k1):
        for i in range(n):
            r = grow[k, i]
            if r > 1.0:
                used = end[k + 1, i] - begin[k, i]
                ticks[k, i] = max(ticks[k, i], np.int64(math.ceil(used * r ** power
                                                                  * (1 + 1e-3))))
            grow[k, i] = 0.0


@numba.njit(cache=True, inline="always")
def _check(grow: np.ndarray, before: int, after: int, h0: float, h1: float, v0: float,
           v0b: float, v1: float, v1b: float, amax: np.ndarray, i: int) -> bool:
    """Where the knot between segments ``before`` and ``after`` of positioner i
    (-1: a wait or the rest at the end; durations h0, h1 ticks, joint velocities
    (v0, v0b), (v1, v1b) deg/tick; amax (N, 2) deg/tick^2) breaks a limit (returns
    whether), its excess ratio goes to the
    faster of the two (in the joint that breaks it most), which is the one to
    slow: slowing the slower one too only lengthens the motion."""
    if h0 <= 0 or h1 <= 0:
        return False
    mid = 0.5 * (h0 + h1)
    ra, rb = abs(v1 - v0) / mid / amax[i, 0], abs(v1b - v0b) / mid / amax[i, 1]
    ratio = max(ra, rb)
    if ratio <= 1.0:
        return False
    faster_after = abs(v1) >= abs(v0) if ra >= rb else abs(v1b) >= abs(v0b)
    seg = after if (faster_after and after >= 0) or before < 0 else before
    grow[seg, i] = max(grow[seg, i], ratio)
    return True


def _table(ids: np.ndarray, q: np.ndarray, moving: np.ndarray, begin: np.ndarray,
           end: np.ndarray, tick_s: float) -> CommandTable:
    """The schedule as a table: each positioner's knots where its segments begin
    (after a wait) and end, and at the makespan."""
    k1, n = moving.shape
    makespan = int(end[-1].max(initial=0))
    t_parts, q_parts, counts = [], [], np.zeros(n, dtype=np.int64)
    for i in range(n):
        seg = np.flatnonzero(moving[:, i])
        b, e = begin[seg, i], end[seg + 1, i]
        wait = b > np.concatenate([[0], e[:-1]])
        t = np.concatenate([[0], np.column_stack([b, e]).ravel()])
        knots = np.concatenate([q[:1, i], np.stack([q[seg, i], q[seg + 1, i]], axis=1
                                                   ).reshape(-1, 2)])
        keep = np.concatenate([[True], np.column_stack([wait, np.ones(len(seg), bool)]).ravel()])
        t, knots = t[keep], knots[keep]
        if t[-1] < makespan or len(t) == 1:
            t, knots = np.append(t, makespan), np.concatenate([knots, knots[-1:]])
        t_parts.append(t)
        q_parts.append(knots)
        counts[i] = len(t)
    return CommandTable(ids=np.asarray(ids, dtype=np.int64),
                        offsets=np.concatenate([[0], np.cumsum(counts)]),
                        t_s=np.concatenate(t_parts) * tick_s,
                        q_deg=np.concatenate(q_parts)).as_written()
