"""Refinement: sequential convex programming (OSQP) over knots in time.

The whole field shares one grid of K knots in normalised time. A group of
positioners is optimised with everyone else fixed as moving obstacles:

    minimise   sum_k |x_(k+1) - 2 x_k + x_(k-1)|^2  +  w |x - x_warm|^2
    subject to x_0 = start, x_(K-1) = goal, joint ranges, |x_k - x_cur| <= rho,
               |x_(k+1) - x_k| <= step_max,
               r(x_cur) + dr . (x - x_cur) >= buffers + margin   at knots and
               midpoints, for every pair near contact (linearised capsule distance)

solved again around each new iterate until the true clearances (checked at knots
and midpoints) hold. Time comes afterwards from one common time per knot for the
whole field (:func:`knot_times`), which keeps the configuration path, so what was
collision-free as a path stays collision-free in time. :func:`refine_windows`
refines only time windows around a trajectory's collisions; :mod:`planner.speedup`
then takes back what the retiming would otherwise stretch (joint steps beyond
the grid's, second differences beyond the acceleration limits), by SCP with the
same QP on the positioners concerned.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners
from ..workers import Workers, run_all
from .clearance import clearances, exact_rows_below, needed_clearance
from .scp import refine_group
from .settings import RefineResult, RefineSettings

log = logging.getLogger(__name__)


def window_groups(bad_pairs: np.ndarray, n: int) -> list[np.ndarray]:
    """Connected components of the positioners in trouble, through the pairs
    (B, 2) that are in trouble together."""
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in bad_pairs:
        parent[find(int(a))] = find(int(b))
    roots: dict[int, list[int]] = {}
    for r in np.unique(bad_pairs):
        roots.setdefault(find(int(r)), []).append(int(r))
    return [np.array(v) for v in roots.values()]


def refine(pos: Positioners, graph: NeighbourGraph, q_warm: np.ndarray,
           settings: RefineSettings | None = None,
           step_max: np.ndarray | None = None, hold: int = 1,
           clear: np.ndarray | None = None, widen: int = 0,
           workers: Workers | None = None, patient: bool = True,
           widen_deep: bool = True) -> RefineResult:
    """Remove the collisions of the field trajectory q_warm (K, N, 2) deg (its
    first and last knots are kept) by SCP on each group of colliding positioners.
    ``step_max`` (N, 2) deg, if given, replaces the settings' step bound per
    joint (v_max h). ``hold`` knots at each end are kept (2: the second
    differences at the ends stay as they were, for a window cut out of a longer
    trajectory). ``clear``: the clearances of q_warm (:func:`clearances`), if
    known; afterwards only the pairs of the groups refined are measured again.
    Up to ``widen`` groups that stay in collision are refined again together
    with their neighbours (all free to move), but unless ``widen_deep`` not those
    still deeper than ``stall_depth_mm`` in collision; unless ``patient``, groups
    give up early where they stall (see ``RefineSettings.stall_patience``). With
    ``workers`` (a pool of any size), the groups are refined side by side, each
    against the others as they were (the clearances measured afterwards judge the
    whole), the first ``widen`` of them allowed to widen; without, one after
    another, each against those refined before. The pool's size changes how fast
    the result comes, never what it is."""
    t0 = time.perf_counter()
    st = settings or RefineSettings()
    q = q_warm.copy()
    pairs = graph.pairs
    cut = exact_rows_below(st)
    clear = clearances(pos, q, pairs, cut) if clear is None else clear.copy()
    bad = pairs[(clear < 0.5 * needed_clearance(pos, q, pairs, st.margin_mm)).any(axis=0)]
    groups = window_groups(bad, pos.n)
    if workers is not None:
        outcomes = run_all(workers, refine_group,
                           [(pos, graph, q, group, st, step_max, hold, k < widen, patient,
                             widen_deep) for k, group in enumerate(groups)])
        for out in outcomes:
            q[:, out.group] = out.q
    else:
        outcomes = []
        for group in groups:    # one after another, each against those refined before
            used = sum(out.widened for out in outcomes)
            outcomes.append(refine_group(pos, graph, q, group, st, step_max, hold, used < widen,
                                        patient, widen_deep))
            q[:, outcomes[-1].group] = outcomes[-1].q
    moved = np.zeros(pos.n, dtype=bool)
    for out in outcomes:
        moved[out.group] = True
    again = np.flatnonzero(moved[pairs[:, 0]] | moved[pairs[:, 1]])
    if again.size:
        clear[:, again] = clearances(pos, q, pairs[again], cut)
    ok = all(out.ok for out in outcomes) and bool(clear.min(initial=np.inf) >= 0)
    return RefineResult(q, ok, tuple(out.size for out in outcomes),
                        sum(out.iterations for out in outcomes),
                        float(clear.min(initial=np.inf)), time.perf_counter() - t0, clear,
                        sum(out.widened for out in outcomes))


def knot_times(pos: Positioners, q: np.ndarray, margin: float = 0.995,
               rounds: int = 1000, h0: np.ndarray | None = None) -> np.ndarray:
    """Knot times (K,) s, from 0, for the grid q (K, N, 2) deg shared by every
    positioner (a common reparameterisation keeps the configuration path), as
    short as the joints' velocity limits and the spec's finite-difference
    acceleration limits (x margin) allow: each interval starts velocity-limited;
    the two intervals next to a knot whose acceleration is too high are stretched
    by the square root of the excess, until none is (intervals only grow, so
    velocities only fall). ``h0`` (K-1,) s, if given, are the shortest intervals
    allowed (a grid's own spacing: only where it breaks a limit is time added)."""
    vlim, alim = pos.vmax * margin, pos.amax * margin
    dq = np.diff(q, axis=0)                                            # (K-1, N, 2)
    h = np.maximum(np.max(np.abs(dq) / vlim, axis=(1, 2), initial=0.0), 1e-3)
    if h0 is not None:
        h = np.maximum(h, h0)
    for _ in range(rounds):
        v = dq / h[:, None, None]
        a = (v[1:] - v[:-1]) / ((h[1:] + h[:-1]) / 2)[:, None, None]    # (K-2, N, 2)
        ratio = np.max(np.abs(a) / alim, axis=(1, 2), initial=0.0)
        if not np.any(ratio > 1.0):
            break
        grow = np.ones_like(h)
        f = np.where(ratio > 1.0, np.sqrt(ratio) * (1.0 + 1e-3), 1.0)
        np.maximum.at(grow, np.arange(len(ratio)), f)
        np.maximum.at(grow, np.arange(1, len(ratio) + 1), f)
        h *= grow
    else:
        raise RuntimeError("knot_times did not converge")  # cannot happen: h only grows
    return np.concatenate([[0.0], np.cumsum(h)])


def refine_windows(pos: Positioners, graph: NeighbourGraph, q: np.ndarray,
                   settings: RefineSettings | None = None, pad: int = 20,
                   step_max: np.ndarray | None = None, rounds: int = 3,
                   widen: int | None = None, workers: Workers | None = None,
                   hasty: bool = False, clear: np.ndarray | None = None,
                   patient_last: bool = True) -> RefineResult:
    """Refine a field trajectory q (K, N, 2) deg only around its collisions: each
    run of knots where capsules overlap, widened by ``pad`` knots each side (runs
    that then touch are merged), is refined with the two knots bounding it at
    each end held. Collisions left are tried again, up to ``rounds`` times, in
    windows twice as wide each time. Up to ``widen`` groups in all that stay in
    collision are refined again with their neighbours free (see :func:`refine`).
    Several windows are refined each on its own (their budgets of widened groups
    split evenly; side by side in ``workers``), a lone window's groups side by
    side (see :func:`refine`); the result does not depend on the workers. Each
    window's problem holds only the positioners in collision in it and
    ``window_hops`` of neighbours (see :func:`window_cut`), so its size does not
    grow with the field's.
    ``hasty``: in all rounds but the last, groups give up where they stall (see
    ``RefineSettings.stall_patience``), for a first
    try that a more patient one backs up; and in the rounds between the first
    and the last, groups still deep in collision are not widened (their wider
    window comes next; widening in the first round is what clears some deep
    pairs at the grid's speed); with ``hasty`` and not ``patient_last``, the last round
    too. ``clear``: the clearances of q (:func:`clearances` with
    the settings' cut), where known (a try that goes on from the last one's
    ``RefineResult.clearance``, which saves measuring a large field again)."""
    t0 = time.perf_counter()
    st = settings or RefineSettings()
    widen = st.widen_budget if widen is None else widen
    q = q.copy()
    sizes: list[int] = []
    iterations = 0
    clear = (clearances(pos, q, graph.pairs, exact_rows_below(st)) if clear is None
             else clear.copy())                                    # kept up to date
    for round_ in range(rounds):
        windows = collision_windows(clear, len(q), pad)
        if not windows:
            break
        # Windows share no knot but their held ends: each is its own problem, on
        # the positioners around its collisions only.
        cuts = [window_cut(pos, graph, q, clear, lo, hi, step_max, st.window_hops)
                for lo, hi in windows]
        args = [cut.args(st) for cut in cuts]
        patient = not hasty or (patient_last and round_ == rounds - 1)   # no wider window
        widen_deep = patient or round_ == 0
        if len(windows) > 1:    # each window on its own, its share of the widened groups
            shares = np.diff(np.linspace(0, widen, len(windows) + 1).round()).astype(int)
            parts = run_all(workers, refine, [(*a, int(share), None, patient, widen_deep)
                                              for a, share in zip(args, shares, strict=True)])
        else:                   # one window: its groups side by side
            parts = [refine(*args[0], widen, workers, patient, widen_deep)]
        for (lo, hi), cut, part in zip(windows, cuts, parts, strict=True):
            widen -= part.widened
            q[lo:hi + 1, cut.rows] = part.q
            clear[2 * lo:2 * hi + 1, cut.pair_index] = cut.measured(part.clearance)
            sizes.extend(part.groups)
            iterations += part.iterations
        pad *= 2
    final = float(clear.min(initial=np.inf))
    return RefineResult(q, final >= 0, tuple(sizes), iterations, final,
                        time.perf_counter() - t0, clear)


@dataclass(frozen=True)
class WindowCut:
    """One window's problem: the field's rows (R,) it holds, their knots q (K, R, 2)
    deg, its graph and the index into the field's pairs of each of its pairs,
    their clearances as measured, seen (2K - 1, P) mm, and as :func:`refine` gets
    them, clear (infinite where a pair does not involve a positioner in
    collision: those are no group's seed), step_max (R, 2) or None."""

    pos: Positioners
    graph: NeighbourGraph
    rows: np.ndarray
    pair_index: np.ndarray
    q: np.ndarray
    clear: np.ndarray
    seen: np.ndarray
    step_max: np.ndarray | None

    def args(self, st: RefineSettings) -> tuple[Positioners, NeighbourGraph, np.ndarray,
                                                RefineSettings, np.ndarray | None, int,
                                                np.ndarray | None]:
        """The arguments of :func:`refine` up to ``clear``."""
        return (self.pos, self.graph, self.q, st, self.step_max, 2, self.clear)

    def measured(self, clear: np.ndarray) -> np.ndarray:
        """The clearances (2K - 1, P) of the window's pairs after :func:`refine`:
        those it did not measure again are as they were."""
        return np.where(np.isinf(clear), self.seen, clear)


def window_cut(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, clear: np.ndarray,
               lo: int, hi: int, step_max: np.ndarray | None, hops: int) -> WindowCut:
    """The problem of the window of knots lo..hi (see :class:`WindowCut`): the
    positioners in collision there and ``hops`` of neighbours, so that its size
    does not grow with the field's (groups form from pairs that involve those
    positioners, one hop; a widened group takes its neighbours, two, whose
    neighbours it is checked against, three)."""
    seen = clear[2 * lo:2 * hi + 1]
    crossed = np.zeros(pos.n, dtype=bool)
    crossed[graph.pairs[(seen < 0).any(axis=0)]] = True
    rows = np.flatnonzero(crossed)
    for _ in range(hops):
        rows = graph.with_neighbours(rows)
    sub, pair_index = graph.subgraph(rows)
    seen = seen[:, pair_index]
    seeds = crossed[graph.pairs[pair_index]].any(axis=1)
    return WindowCut(pos.subset(rows), sub, rows, pair_index, q[lo:hi + 1, rows],
                      np.where(seeds[None], seen, np.inf), seen,
                      None if step_max is None else np.asarray(step_max, float)[rows])


def collision_windows(clear: np.ndarray, k_count: int, pad: int) -> list[list[int]]:
    """Knot ranges [lo, hi] around the collisions in clearances (2K - 1, P)."""
    bad = np.flatnonzero((clear < 0).any(axis=1)) // 2
    windows: list[list[int]] = []
    for k in np.unique(bad):
        lo, hi = max(0, int(k) - pad - 1), min(k_count - 1, int(k) + 2 + pad)
        if windows and lo <= windows[-1][1]:
            windows[-1][1] = hi
        else:
            windows.append([lo, hi])
    return windows
