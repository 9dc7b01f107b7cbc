"""A schedule as a grid: the space-time search (:mod:`planner.search`), its remaining
conflicts refined in time windows (:func:`planner.optimise.refine.refine_windows`), and
the refined knots retimed where they break a limit. Used by ``scheduled`` and its
variants and by ``staged``'s phases."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ...model.geometry import DEG
from ...model.neighbours import NeighbourGraph
from ...model.scenario import Positioners, Scenario
from ...optimise.clearance import clearances, fiducial_rows
from ...optimise.refine import knot_times, refine_windows
from ...optimise.settings import RefineResult, RefineSettings
from ...retime.speedup import slow_down, smooth
from ...search.families import FAMILIES
from ...search.schedule import rested, schedule, tighten, untangle
from ...search.settings import ScheduleResult, ScheduleSettings
from ...search.tiles import schedule_tiled
from ...workers import Workers
from ..goals import clear_ends
from ..settings import Patience, PlanSettings, PortfolioSettings, Source, WindowSettings, WindowTry

Grid = tuple[np.ndarray, np.ndarray]
"""Knot times (K,) s from 0 and knots (K, N, 2) deg."""
Restart = Callable[[], tuple[Grid | None, str]]


@dataclass(frozen=True)
class GridRequest:
    """What :func:`schedule_grid` is asked for: the schedule from ``start`` to ``goal``
    (N, 2) deg with ``settings`` and the deadlines' ``bound_s``; ``resume``: a search
    of the same problem with shorter deadlines to go on from; ``part``: a schedule of
    the whole field to go on from instead of one from scratch; ``rest`` (N, 2) deg:
    where the positioners a failed refinement leaves in collision rest (None: the
    request fails instead); ``tries``: the window tries; ``quick``: the quick try
    first; ``restart``: run where the first try leaves collisions; ``smoothing``: the
    refined knots smoothed to the acceleration limits (off where a per-positioner
    retiming times the paths again)."""

    start: np.ndarray
    goal: np.ndarray
    settings: ScheduleSettings
    bound_s: float
    tries: tuple[WindowTry, ...]
    resume: ScheduleResult | None = None
    part: ScheduleResult | None = None
    rest: np.ndarray | None = None
    quick: bool = False
    restart: Restart | None = None
    smoothing: bool = True


@dataclass(frozen=True)
class GridOutcome:
    """A request's grid (None where refinement left collisions and nothing rests), its
    detail, the search it came from, the rows left resting on ``rest`` (a tail may
    bring them home), and the rows ``stuck``: kept where the phase starts them
    because every motion the search found for them meets a fiducial (a tail, whose
    refinement keeps clear of fiducials, may still bring them home; else the plan
    leaves them short of their goals, and says so)."""

    grid: Grid | None
    detail: str
    search: ScheduleResult
    resting: np.ndarray
    stuck: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def schedule_dt(pos: Positioners, dt_s: float, st: PortfolioSettings) -> float:
    """The schedule's grid step (s): ``dt_s``, or shorter (a multiple of 1 ms) where a
    beta arm at full speed would move by more than ``st.sample_travel_buffers`` of its
    buffer between samples (fast arms need a finer grid)."""
    travel = ((pos.l_alpha + pos.l_beta) * pos.vmax[:, 0] + pos.l_beta * pos.vmax[:, 1]) * DEG
    fits = float(np.min(st.sample_travel_buffers * pos.buffer / np.maximum(travel, 1e-12),
                        initial=dt_s))
    return dt_s if fits >= dt_s else max(1e-3, np.floor(fits * 1000.0) / 1000.0)


def schedule_detail(r: ScheduleResult) -> str:
    used = np.bincount(r.family, minlength=len(FAMILIES))
    picks = ", ".join(f"{name} {c}" for name, c in zip(FAMILIES, used, strict=True) if c)
    return (f"schedule: {r.iterations} moves, deadline x{r.stretch:g}, "
            f"{len(r.conflicts)} pairs left in conflict ({picks})")


def schedule_grid(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings,
                  request: GridRequest) -> GridOutcome:
    """The schedule of ``request`` as a grid, its conflicts refined in windows and the
    knots retimed where a limit broke. Where the search does not converge, its
    untangling is kept where it ends no later, or clears every pair within the quick
    slack of it."""
    pos = scenario.positioners
    settings = replace(request.settings, dt_s=schedule_dt(pos, request.settings.dt_s,
                                                          st.portfolio))
    start, goal, bound_s = request.start, request.goal, request.bound_s
    if request.resume is None and request.part is None:
        r = schedule_tiled(pos, graph, scenario.fiducials, start, goal, bound_s, settings)
    else:
        parts = () if request.part is None else [(np.arange(pos.n), request.part)]
        r = schedule(pos, graph, scenario.fiducials, start, goal, bound_s, settings,
                     request.resume, parts=parts)
    went_on = request.resume if request.resume is not None else request.part
    detail = schedule_detail(r) + f", grid {settings.dt_s:g} s" + (
        "" if went_on is None else f" (went on from x{went_on.stretch:g})")
    if not r.converged:
        u = untangle(pos, graph, scenario.fiducials, start, goal, bound_s, r, settings)
        kept = len(u.conflicts) < len(r.conflicts) and (u.times[-1] <= r.times[-1] or (
            u.converged and u.times[-1] <= st.windows.quick_slack * r.times[-1]))
        detail += (f"; untangled: {len(u.conflicts)} pairs left, "
                   f"{r.times[-1]:.2f} -> {u.times[-1]:.2f} s" + ("" if kept else ", not kept"))
        r = u if kept else r
    r, stuck, request, more = _unstuck(scenario, graph, r, request, settings)
    start, goal = request.start, request.goal     # (stuck rows start and end at rest)
    detail += more
    if r.converged:
        return GridOutcome((r.times, r.q), detail, r, np.zeros(0, dtype=np.int64), stuck)
    tightened = None if not settings.tighten_rows else (
        lambda q: tighten(pos, graph, scenario.fiducials, start, goal, q, bound_s, settings))
    with Workers(settings.workers) as workers:
        run = WindowRun(pos, graph, r, st, replace(request, settings=settings), workers,
                        tightened)
        grid, more, resting = run.refine()
    detail += more
    if grid is not None:
        grid, resting, more = _fiducials_kept(scenario, graph, grid, resting, request)
        detail += more
    return GridOutcome(grid, detail, r, resting, stuck)


def _rest_pose(request: GridRequest) -> np.ndarray:
    """Where a positioner that cannot go rests: on ``rest``, else on the phase's start."""
    return request.rest if request.rest is not None else request.start


def _unstuck(scenario: Scenario, graph: NeighbourGraph, r: ScheduleResult,
             request: GridRequest, settings: ScheduleSettings
             ) -> tuple[ScheduleResult, np.ndarray, GridRequest, str]:
    """Where every motion the search ``r`` found for some rows meets a fiducial (their
    way is blocked: a path of one row at a time does not exist around it), those rows
    rest where the phase starts them (its rest pose) and the search goes on around
    them (:func:`planner.search.schedule.rested`); the search, those rows, the request
    with them starting and ending at rest, and the detail. The plan then leaves them
    short of their goals, and says so."""
    pos = scenario.positioners
    stuck = fiducial_rows(pos, scenario.fiducials, graph.fiducial_pairs, r.q)
    if not len(stuck):
        return r, stuck, request, ""
    rest = _rest_pose(request)
    start, goal = request.start.copy(), request.goal.copy()
    goal[stuck] = rest[stuck]
    # Goals that the stuck rows' rest poses cover cannot be reached either: those rows
    # end where they rest too (and any whose goals they then cover, in turn).
    goal, held = clear_ends(pos, graph, goal, rest, stuck)
    stuck = np.union1d(stuck, held)
    start[stuck] = rest[stuck]
    part = rested(pos, r, stuck, rest)
    r = schedule(pos, graph, scenario.fiducials, start, goal, request.bound_s, settings,
                 parts=[(np.arange(pos.n), part)])
    detail = (f"; {len(stuck)} positioners whose every motion found meets a fiducial rest "
              f"where the phase starts them, and the search went on around them "
              f"({pos.ids[stuck][:20].tolist()}): {len(r.conflicts)} pairs left")
    return r, stuck, replace(request, start=start, goal=goal), detail


def _fiducials_kept(scenario: Scenario, graph: NeighbourGraph, grid: Grid, rests: np.ndarray,
                    request: GridRequest) -> tuple[Grid | None, np.ndarray, str]:
    """The refined ``grid`` with any row the refinement moved into a fiducial resting on
    the rest pose (and any that then collide with those, in turn), where the request
    has one; None where it has not."""
    pos = scenario.positioners
    bad = fiducial_rows(pos, scenario.fiducials, graph.fiducial_pairs, grid[1])
    if not len(bad):
        return grid, rests, ""
    if request.rest is None:
        return None, rests, (f"; the refinement moved {len(bad)} positioners through a "
                               f"fiducial: {pos.ids[bad][:20].tolist()}")
    q = grid[1].copy()
    q[:, bad] = request.rest[bad][None]
    q, more = resting(pos, graph, q, request.rest)
    rows = np.union1d(rests, np.union1d(bad, more))
    return (grid[0], q), rows, (f"; {len(bad)} positioners the refinement moved through a "
                                f"fiducial left resting: {pos.ids[bad][:20].tolist()}")


def window_detail(factor: float, source: str, res: RefineResult, crossed: int) -> str:
    return (f"; windows refined at {factor:g}x the grid's speed from the {source} "
            f"({res.iterations} QPs on groups {list(res.groups)[:10]}, "
            f"min clearance {res.min_clearance_mm:.3f} mm"
            + (f", {crossed} positioners in collision" if crossed else "")
            + f", {res.wall_time_s:.0f} s)")


def crossed_rows(graph: NeighbourGraph, clear: np.ndarray) -> np.ndarray:
    """Rows in collision somewhere, given the clearances (2K - 1, P) mm of
    ``graph.pairs`` at a grid's knots and midpoints (see :func:`clearances`)."""
    return np.unique(graph.pairs[(clear < 0).any(axis=0)])


def resting(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, rest: np.ndarray,
            clear: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Grid q (K, N, 2) deg with the rows in collision resting on ``rest`` (N, 2) deg
    throughout, and any that then collide with them too, in turn; and those rows.
    (Everyone resting on ``rest`` is clear: it is a phase's start or end.) ``clear``:
    q's clearances, if known; after each turn only the pairs of the rows that came to
    rest are measured again."""
    q = q.copy()
    clear = clearances(pos, q, graph.pairs) if clear is None else clear.copy()
    rests = np.zeros(pos.n, dtype=bool)
    for _ in range(pos.n):
        rows = crossed_rows(graph, clear)
        if not len(rows):
            break
        rests[rows] = True
        q[:, rows] = rest[rows][None]
        moved = np.isin(graph.pairs, rows).any(axis=1)
        clear[:, moved] = clearances(pos, q, graph.pairs[moved])
    return q, np.flatnonzero(rests)


class WindowRun:
    """The window tries of one schedule ``r`` (see :func:`schedule_grid`), with the
    tightening of late rows (``tighten``: the clear refined grid's late rows moved
    earlier before the retiming) and the retiming of the refined knots."""

    def __init__(self, pos: Positioners, graph: NeighbourGraph, r: ScheduleResult,
                 st: PlanSettings, request: GridRequest, workers: Workers,
                 tighten: Callable[[np.ndarray], tuple[np.ndarray, int]] | None = None):
        self.pos, self.graph, self.r, self.st = pos, graph, r, st
        self.request, self.workers, self.tighten = request, workers, tighten
        settings = request.settings
        self.win: WindowSettings = st.windows
        self.step = pos.vmax * settings.limit_margin * settings.dt_s
        self.refine_st = RefineSettings(margin_mm=settings.margin_mm, eps=self.win.eps)

    def retime(self, q: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray, str]:
        q, moved = self.tighten(q) if self.tighten is not None else (q, 0)
        times, q, more = retimed(self.pos, self.graph, q, np.diff(self.r.times)[:len(q) - 1],
                                 factor, self.step, self.request.settings,
                                 self.st.timing.limit_margin, self.refine_st, self.workers,
                                 self.request.smoothing)
        return times, q, (f"; {moved} late positioners moved earlier" if moved else "") + more

    def crossed(self, res: RefineResult) -> np.ndarray:
        """Rows a refinement left in collision somewhere."""
        clear = res.clearance if res.clearance is not None else clearances(
            self.pos, res.q, self.graph.pairs)
        return crossed_rows(self.graph, clear)

    def quick_try(self) -> tuple[Grid | None, str]:
        """The quick try (``quick_factor`` x the grid's step from the schedule, narrow),
        retimed; None where it leaves collisions; and its detail."""
        factor = self.win.quick_factor
        res = refine_windows(self.pos, self.graph, self.r.q, self.refine_st, pad=self.win.pad,
                             step_max=factor * self.step, workers=self.workers,
                             **Patience.NARROW.refine_arguments())
        detail = window_detail(factor, "schedule", res, len(self.crossed(res)))
        if res.min_clearance_mm < 0:
            return None, detail
        times, q, more = self.retime(res.q, factor)
        return (times, q), detail + more

    def refine(self) -> tuple[Grid | None, str, np.ndarray]:
        """The grid (or None), the detail, the rows left resting."""
        r, win, request = self.r, self.win, self.request
        none = np.zeros(0, dtype=np.int64)
        detail, fallback, narrow_first = "", None, False
        if request.quick and len(r.conflicts) <= win.quick_pairs:
            fallback, detail = self.quick_try()
            if fallback is not None and fallback[0][-1] <= win.quick_slack * r.times[-1]:
                return fallback, detail + "; knots retimed", none
            narrow_first = fallback is not None and fallback[0][-1] <= win.quick_fair * r.times[-1]
            detail += "" if fallback is None else (
                f"; knots retimed ({fallback[0][-1]:.2f} s, over {win.quick_slack:g}x the "
                f"schedule's {r.times[-1]:.2f} s)")
        knots: dict[Source, tuple[np.ndarray, np.ndarray | None]] = {Source.SCHEDULE: (r.q, None)}
        tried = []
        rest_rows = none
        final, factor = r.q, 1.0
        for attempt, window_try in enumerate(request.tries):
            patience = window_try.patience
            if attempt == 0 and narrow_first:
                patience = Patience.NARROW
            factor = window_try.factor
            q0, clear0 = knots[window_try.source]
            res = refine_windows(self.pos, self.graph, q0, self.refine_st, pad=win.pad,
                                 step_max=factor * self.step, workers=self.workers,
                                 clear=clear0, **patience.refine_arguments())
            knots[Source.LAST_TRY] = (res.q, res.clearance)
            knots.setdefault(Source.FIRST_TRY, knots[Source.LAST_TRY])
            crossed = len(self.crossed(res))
            detail += window_detail(factor, window_try.source.value, res, crossed)
            final = res.q
            if res.min_clearance_mm >= 0:
                break
            if request.rest is not None:
                tried.append((crossed, attempt, factor, res.q, res.clearance))
            elif attempt == 0 and request.restart is not None:
                grid, more = request.restart()
                detail += f"; restart: {more}"
                if grid is not None:
                    if fallback is not None and fallback[0][-1] <= grid[0][-1]:
                        return fallback, detail + "; the quick try kept", none
                    return grid, detail, none
        else:
            if fallback is not None:
                return fallback, detail + "; the quick try kept", none
            if request.rest is None:
                return None, detail, none
            _, _, factor, final, clear = min(tried, key=lambda t: t[:2])
            final, rest_rows = resting(self.pos, self.graph, final, request.rest, clear)
            detail += (f"; {len(rest_rows)} positioners left resting (the {factor:g}x try's "
                       f"knots): {self.pos.ids[rest_rows][:20].tolist()}")
        times, q, more = self.retime(final, factor)
        if fallback is not None and fallback[0][-1] < times[-1]:
            return fallback, detail + more + f" ({times[-1]:.2f} s); the quick try kept", none
        return (times, q), detail + more + "; knots retimed", rest_rows


def retimed(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, h0: np.ndarray,
            factor: float, step: np.ndarray, settings: ScheduleSettings, margin: float,
            refine_st: RefineSettings, workers: Workers | None = None,
            smoothing: bool = True) -> tuple[np.ndarray, np.ndarray, str]:
    """Knot times (K,) s and knots (K, N, 2) deg of the clear refined grid q, the
    schedule's intervals h0 (K-1,) s the shortest allowed; and what was done. Where
    its joint steps were allowed ``factor`` (> 1) times the grid's full-speed ``step``
    (N, 2) deg, the fast positioners are slowed towards the grid's speed (a refined
    positioner that runs ahead of its neighbours would otherwise set the pace); then,
    with ``smoothing``, knots that break the acceleration limits at the grid's
    spacing are smoothed; each kept if it retimes shorter."""
    times = knot_times(pos, q, margin, h0=h0)
    detail = ""
    if factor > 1.0:
        slow, slowed, qps = slow_down(pos, graph, q, step, refine_st, workers=workers)
        slow_times = knot_times(pos, slow, margin, h0=h0)
        detail += (f"; {slowed} positioners slowed towards the grid's speed ({qps} QPs, "
                   f"{times[-1]:.2f} -> {slow_times[-1]:.2f} s)")
        if slow_times[-1] < times[-1]:
            q, times = slow, slow_times
    if not smoothing:
        return times, q, detail
    accel = pos.amax * settings.limit_margin * settings.dt_s ** 2
    smoothed, rough, qps = smooth(pos, graph, q, accel, step, refine_st, workers=workers)
    if rough:
        smooth_times = knot_times(pos, smoothed, margin, h0=h0)
        detail += (f"; {rough} positioners smoothed to the acceleration limits ({qps} QPs, "
                   f"{times[-1]:.2f} -> {smooth_times[-1]:.2f} s)")
        if smooth_times[-1] < times[-1]:
            q, times = smoothed, smooth_times
    return times, q, detail
