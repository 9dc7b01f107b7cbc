"""Path shortening of a planned grid before its retiming (:mod:`planner.warp`).

The retiming keeps every positioner's path; the searches that made the grid
leave detours in it (lattice legs, park poses, the staged fold and the
windows' refinement). Here each positioner in turn, the others' grid motion
fixed, has runs of its knots replaced by one straight joint-space line where
that line stays clear of its neighbours and the fiducials along the grid's
motion:

- the line from knot a to knot b is laid over the grid's knots a..b in one of
  three ways (:data:`LAYOUTS`): evenly, as early as the positioner's velocity
  limits allow at the grid's median interval (then it rests at b's pose), or
  as late (resting at a's pose until then);
- it is checked at samples no further apart than ``sample_deg`` in any joint of
  the pair: its clearance must be at least ``margin_mm``, or where the grid's
  own path had less there, no less than that;
- from each knot a, the furthest b among the path's turning points whose line
  is clear is taken (the furthest first, then a bisection between the last
  clear and the first not), and the search goes on from b.

Positioners go longest path first, in ``passes`` passes (each pass sees the
shortened paths of the one before). The grid stays a grid: same knots and
times, only some rows' knots moved, so what it hands the retiming is clear
wherever the sampling looked; the retimed table is verified anyway.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..model.errors import SettingsError
from ..model.geometry import kernel_arms, kernel_fiducials
from ..model.kernels import arm_xy, point_segment_xy, segment_distance_xy
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners

#: How a shortcut can be laid over the grid's knots a..b (its kernel code).
LAYOUTS = {"even": 0, "early": 1, "late": 2}


@dataclass(frozen=True)
class ShortenSettings:
    """active: whether the retiming's grid is shortened first; variants: the
    shortenings tried, each the layouts (:data:`LAYOUTS`) a shortcut may take,
    in the order tried (the retiming of each, and of the grid's own paths, is
    made, and the shortest that verifies kept: which ends sooner varies from
    field to field, see :func:`planner.plan._warped`); budget: the most knots
    times positioners of the shortened variants retimed (the first variants
    whose grids fit: two of a 1,006-positioner grid of 566 knots, all five of
    grids up to 300,000; the first one always); min_ratio: only plans over this many times the
    lower bound are shortened; passes over all
    positioners; margin_mm: the clearance a shortcut keeps (or the grid's own,
    where less); sample_deg: the largest joint step between samples."""

    active: bool = True
    #: Orders of the shortcuts (by where along the path they are taken): which one
    #: retimes shortest varies from field to field, so several are tried.
    variants: tuple[tuple[str, ...], ...] = (
        ("early",), ("even", "early", "late"), ("late", "early"), ("even",),
        ("late", "even", "early"))
    budget: int = 1_500_000
    #: Plans nearer the bound gain little and pay for every variant.
    min_ratio: float = 1.2
    passes: int = 2
    margin_mm: float = 0.1
    sample_deg: float = 0.5

    def __post_init__(self) -> None:
        if self.passes < 1 or self.budget < 0 or not (self.margin_mm >= 0
                                                       and self.sample_deg > 0):
            raise SettingsError("shorten passes/budget/margin_mm/sample_deg",
                                (self.passes, self.budget, self.margin_mm, self.sample_deg),
                                "need passes >= 1, budget >= 0, margin_mm >= 0, sample_deg > 0")
        unknown = [name for v in self.variants for name in v if name not in LAYOUTS]
        if unknown or not all(self.variants):
            raise SettingsError("shorten variants", self.variants,
                                f"each a non-empty list of {', '.join(LAYOUTS)}")


@dataclass(frozen=True)
class ShortenResult:
    """q: the shortened grid (K, N, 2) deg; shortcuts taken (all passes);
    travel_s (N,) and travel_before_s (N,): each path's time at the velocity
    limits alone, joint by joint, after and before."""

    q: np.ndarray
    shortcuts: int
    travel_s: np.ndarray
    travel_before_s: np.ndarray


def variants_for(settings: ShortenSettings, k_count: int, n: int) -> tuple[tuple[str, ...], ...]:
    """The variants of ``settings`` tried on a grid of ``k_count`` knots and ``n``
    positioners: the first ones within its budget, and the first one whatever
    the grid; none where inactive."""
    if not settings.active:
        return ()
    fit = settings.budget // max(1, k_count * n)
    return settings.variants[:max(1, fit)]


def path_travel_s(pos: Positioners, q: np.ndarray) -> np.ndarray:
    """(N,) s: each positioner's path in grid q (K, N, 2) deg at its velocity
    limits, segment by segment (the slower joint of each)."""
    return (np.abs(np.diff(q, axis=0)) / pos.vmax[None]).max(axis=2).sum(axis=0)


def shorten(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, times: np.ndarray,
            q: np.ndarray, settings: ShortenSettings | None = None,
            layouts: tuple[str, ...] = ("even", "early", "late")) -> ShortenResult:
    """Grid q (K, N, 2) deg at times (K,) s with its paths shortened (see the
    module docstring), each shortcut in the first of ``layouts`` that is clear;
    q itself is not changed."""
    st = settings or ShortenSettings()
    q = np.array(q, dtype=float)
    times = np.asarray(times, dtype=float)
    if q.ndim != 3 or len(times) != len(q) or q.shape[1] != pos.n:
        raise ValueError(f"grid {q.shape} with {len(times)} times for {pos.n} positioners")
    geo = kernel_arms(pos)
    fid_rows = graph.fiducial_pairs[np.argsort(graph.fiducial_pairs[:, 0], kind="stable")]
    fid_ptr = np.searchsorted(fid_rows[:, 0], np.arange(pos.n + 1))
    fid = kernel_fiducials(fiducials.xy, fiducials.radius)
    # The grid's median interval: the early and late layouts move at the velocity
    # limits (vmax) in knots of it.
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    before = path_travel_s(pos, q)
    codes = np.array([LAYOUTS[name] for name in layouts], dtype=np.int64)
    order = np.argsort(-before, kind="stable")
    cuts = 0
    for _ in range(st.passes):
        done = 0
        for i in order:
            turns = _turns(q[:, i])
            if len(turns) > 2:
                done += _shorten_row(q, pos.vmax, dt, int(i), turns, graph.neighbours(int(i)),
                                     geo, fid_rows[fid_ptr[i]:fid_ptr[i + 1], 1], fid,
                                     st.margin_mm, st.sample_deg, codes)
        cuts += done
        if not done:
            break
    return ShortenResult(q, cuts, path_travel_s(pos, q), before)


def _turns(qi: np.ndarray) -> np.ndarray:
    """Knots (sorted) where a path (K, 2) deg starts moving, stops, rests, or
    turns a joint round (its first and last moving knots included)."""
    d = np.diff(qi, axis=0)
    moving = np.flatnonzero((np.abs(d) > 1e-9).any(axis=1))
    if len(moving) < 2:
        return moving
    sign = np.sign(np.where(np.abs(d[moving]) > 1e-9, d[moving], 0.0))
    cut = (sign[1:] != sign[:-1]).any(axis=1) | (np.diff(moving) > 1)
    return np.unique(np.concatenate([moving[:1], moving[1:][cut], moving[:-1][cut] + 1,
                                     moving[-1:] + 1]))


@numba.njit(cache=True)
def _shorten_row(q: np.ndarray, vmax: np.ndarray, dt: float, i: int, turns: np.ndarray,
                 nb: np.ndarray, geo: np.ndarray, fids: np.ndarray, fid: np.ndarray,
                 margin: float, step: float, layouts: np.ndarray) -> int:
    """Row i's path in q shortened in place from turning point to turning point;
    the number of shortcuts taken."""
    cuts = 0
    ia = 0
    line = np.empty((len(q), 2))
    best = np.empty((len(q), 2))
    while ia < len(turns) - 2:
        a = turns[ia]
        lo, hi, found = ia + 1, len(turns) - 1, False
        if _try(q, vmax, dt, i, a, turns[hi], nb, geo, fids, fid, margin, step, line, layouts):
            lo, found = hi, True
            best[:turns[hi] - a + 1] = line[:turns[hi] - a + 1]
        else:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if _try(q, vmax, dt, i, a, turns[mid], nb, geo, fids, fid, margin, step, line,
                        layouts):
                    lo, found = mid, True
                    best[:turns[mid] - a + 1] = line[:turns[mid] - a + 1]
                else:
                    hi = mid
        if found and lo > ia + 1:
            b = turns[lo]
            q[a:b + 1, i] = best[:b - a + 1]
            cuts += 1
        ia = lo
    return cuts


@numba.njit(cache=True)
def _try(q: np.ndarray, vmax: np.ndarray, dt: float, i: int, a: int, b: int, nb: np.ndarray,
         geo: np.ndarray, fids: np.ndarray, fid: np.ndarray, margin: float, step: float,
         line: np.ndarray, layouts: np.ndarray) -> bool:
    """Whether a straight line from knot a to knot b of row i, in one of the
    layouts (early and late at the velocity limits ``vmax`` (N, 2) deg/s, in
    knots of ``dt`` s), is clear; that line in ``line[:b - a + 1]``."""
    span = float(b - a)
    need = 0.0
    for c in range(2):
        need = max(need, abs(q[b, i, c] - q[a, i, c]) / vmax[i, c] / dt)
    need = max(need, 1e-9)      # (a line back to where it was: every layout rests)
    for layout in layouts:
        if layout > 0 and need >= span:
            continue
        for k in range(a, b + 1):
            t = float(k - a)
            if layout == 0:
                f = t / span
            elif layout == 1:
                f = min(1.0, t / need)
            else:
                f = max(0.0, 1.0 - (span - t) / need)
            for c in range(2):
                line[k - a, c] = q[a, i, c] + f * (q[b, i, c] - q[a, i, c])
        if clear_line(q, i, a, b, nb, geo, fids, fid, margin, step, line):
            return True
    return False


@numba.njit(cache=True)
def clear_line(q: np.ndarray, i: int, a: int, b: int, nb: np.ndarray, geo: np.ndarray,
           fids: np.ndarray, fid: np.ndarray, margin: float, step: float,
           line: np.ndarray) -> bool:
    """Whether row i on ``line`` (knots a..b) keeps its clearances (see the module
    docstring) to neighbours ``nb`` and fiducials ``fids`` along the grid. A
    neighbour (or fiducial) is looked at again only once the arms may have used
    up the slack it had beyond the margin (no arm point moves further between
    samples than its lengths times its joints' steps)."""
    slack = np.full(len(nb), -1.0)
    fslack = np.full(len(fids), -1.0)
    reach_i = geo[i, 3] + geo[i, 4]
    for k in range(a, b):
        d = 0.0
        for c in range(2):
            d = max(d, abs(line[k + 1 - a, c] - line[k - a, c]), abs(q[k + 1, i, c] - q[k, i, c]))
            for j in nb:
                d = max(d, abs(q[k + 1, j, c] - q[k, j, c]))
        m = max(1, int(math.ceil(d / step)))
        move_i = (reach_i * abs(line[k + 1 - a, 0] - line[k - a, 0])
                  + geo[i, 4] * abs(line[k + 1 - a, 1] - line[k - a, 1])) * _DEG / m
        last = m + 1 if k == b - 1 else m
        for s in range(1 if k == a else 0, last):
            f = s / m
            na, nb_ = _lerp(line[k - a], line[k + 1 - a], f)
            e = arm_xy(geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], na, nb_)
            oa, ob = _lerp(q[k, i], q[k + 1, i], f)
            for n, j in enumerate(nb):
                if s > 0 or k > a:
                    slack[n] -= move_i + ((geo[j, 3] + geo[j, 4]) * abs(q[k + 1, j, 0] - q[k, j, 0])
                                          + geo[j, 4] * abs(q[k + 1, j, 1] - q[k, j, 1])) * _DEG / m
                if slack[n] > 0:
                    continue
                ja, jb = _lerp(q[k, j], q[k + 1, j], f)
                w = arm_xy(geo[j, 0], geo[j, 1], geo[j, 2], geo[j, 3], geo[j, 4], ja, jb)
                both = geo[i, 5] + geo[j, 5]
                new = segment_distance_xy(e[0], e[1], e[2], e[3], w[0], w[1], w[2], w[3]) - both
                slack[n] = new - margin
                if new < margin:
                    o = arm_xy(geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], oa, ob)
                    old = segment_distance_xy(o[0], o[1], o[2], o[3], w[0], w[1], w[2],
                                              w[3]) - both
                    if new < min(margin, max(old, 0.0)):
                        return False
            for n, g in enumerate(fids):
                if s > 0 or k > a:
                    fslack[n] -= move_i
                if fslack[n] > 0:
                    continue
                gap = geo[i, 5] + fid[g, 2]
                new = point_segment_xy(fid[g, 0], fid[g, 1], e[0], e[1], e[2], e[3]) - gap
                fslack[n] = new - margin
                if new < margin:
                    o = arm_xy(geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], oa, ob)
                    old = point_segment_xy(fid[g, 0], fid[g, 1], o[0], o[1], o[2], o[3]) - gap
                    if new < min(margin, max(old, 0.0)):
                        return False
    return True


#: Degrees to radians.
_DEG = math.pi / 180.0


@numba.njit(cache=True, inline="always")
def _lerp(p: np.ndarray, r: np.ndarray, f: float) -> tuple[float, float]:
    return p[0] + f * (r[0] - p[0]), p[1] + f * (r[1] - p[1])
