"""``plan(scenario)``: the main job, from a scenario to a verified command table.

Stages (each timed in the result):

1. **check**: end poses (targets; start pose where a positioner has no target, an
   unreachable one, or loses an end-pose collision to a higher-priority target);
2. **lower bound**: Ruckig's time-optimal single moves;
3. **strategies**, each producing a candidate table that is then verified
   independently (:mod:`planner.verify`): ``direct``, every positioner on its
   straight joint-space line under one common Ruckig time scaling (makespan
   within the limit margin of the lower bound), which succeeds where straight
   moves do not interfere (rejected without verification when arms overlap at
   a knot or halfway between); ``scheduled``, a space-time schedule of Ruckig-timed
   motions (:mod:`planner.schedule`; on large fields from the schedules of its
   tiles, :mod:`planner.tiles`) whose remaining conflicts are removed by
   SCP refinement in time windows (:func:`planner.refine.refine_windows`;
   from TAIL_FIELD_MIN positioners, those it leaves in collision rest on
   their starts and get a tail, :func:`_tail`),
   whose knots are then smoothed where they break the acceleration limits
   (:func:`planner.speedup.smooth`), after which only the intervals that still
   break a limit get longer;
   ``scheduled-reseeded``, the same search started again with the next seed
   (a restart: the search's outcome depends on its path; tried after a
   ``scheduled`` plan over SHORT_ENOUGH, on fields of up to RESEED_MAX, and on
   fields of more than ``whole_field_max`` also inside ``scheduled``, where
   its first window try leaves collisions, before the other tries);
   ``scheduled-slack``, the same with deadlines going on from 1.2 to 1.35,
   1.5, 2 and 3 times the bound (only positioners still in conflict use the
   extra time; tried after ``refined-blend``); ``staged``, retract then extend
   (a schedule from the folded pose to the start played backwards, then one
   from the folded pose to the goal, with the slack deadlines, the retract's
   from twice its bound, RETRACT_STRETCH: both start
   folded, where the schedule is at its best; the makespan is their sum, and a
   little more where they meet; positioners a phase leaves short of their goals
   get a refined tail, :func:`_tail`). On fields
   of at most ``whole_field_max`` positioners,
   whole-field SCP from three warm starts (half CAPF rollout and half straight
   lines, the rollout, the straight lines);
4. the first candidate that verifies wins (but see :data:`SHORT_ENOUGH`; the
   order is :data:`STRATEGIES`, except that on large
   fields that mostly start unfolded and whose straight moves cross often
   ``staged`` comes second, see :func:`strategy_order`). If none
   verifies, there is no plan (and nothing is written by the CLI);
5. **warp**: a winning grid over ``warp.min_ratio`` times the bound is retimed
   per positioner (:mod:`planner.warp`: paths kept, waits on neighbours that
   cannot touch removed), verified, and kept where it ends sooner; over
   ``shorten.min_ratio``, variants with its paths shortened
   (:mod:`planner.shorten`) are retimed too, and the shortest kept;
5b. **catch-up**: over ``catch_up.min_ratio``, the positioners that end the
   plan last are re-timed on a grid of their own, everyone else fixed
   (:mod:`planner.catchup`), tier after tier, verified again;
6. **simplify** (off by default): the knot budget, verified again.

Status: COMPLETE (verified, every feasible target reached), INCOMPLETE (verified,
some targets unreached, each with a reason), NO_PLAN (no candidate verified).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from enum import Enum
from pathlib import Path

import numpy as np

from ..feasibility.check import CheckResult, check
from ..io.atomic import atomic_dir, atomic_write_json, claim_output
from ..io.export import (
    FORMAT_FILES,
    CommandTable,
    export_table,
    grid_from_table,
    table_from_grid,
    write_commands,
)
from ..io.manifest import MANIFEST_FILE, Manifest, file_sha256
from ..model.errors import SettingsError
from ..model.geometry import DEG, forward_kinematics, pair_clearance
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Positioners, Scenario
from ..optimise.catchup import CatchUpSettings, catch_up
from ..optimise.refine import RefineSettings, clearances, knot_times, refine, refine_windows
from ..potential.apf import FieldSettings
from ..potential.rollout import RolloutSettings, build_rollout, run_rollout
from ..retime.shorten import ShortenSettings, shorten, variants_for
from ..retime.simplify import SimplifyResult, SimplifySettings, simplify
from ..retime.speedup import slow_down, smooth
from ..retime.timing import TimingSettings, lower_bound_s, synchronous_segment
from ..retime.warp import WarpResult, WarpSettings, warp
from ..search.schedule import (
    FAMILIES,
    ScheduleResult,
    ScheduleSettings,
    rested,
    schedule,
    tighten,
    untangle,
)
from ..search.tiles import schedule_tiled
from ..verification import VerifyResult, VerifySettings, verify
from ..version import __version__
from ..workers import Workers, run_all

#: Every strategy, in the order tried; the first that verifies wins (``direct``,
#: when it verifies, is within the limit margin of the lower bound).
STRATEGIES = ("direct", "scheduled", "scheduled-reseeded", "refined-blend", "scheduled-slack",
              "staged", "refined", "refined-straight")
#: Whole-field SCP strategies: tried only up to ``PlanSettings.whole_field_max``
#: positioners (minutes per try above ~100).
WHOLE_FIELD = ("refined-blend", "refined", "refined-straight")


class PlanStatus(str, Enum):
    COMPLETE = "complete"
    INCOMPLETE = "incomplete"
    NO_PLAN = "no_plan"


@dataclass(frozen=True)
class PlanSettings:
    """timing, schedule and verify settings; strategies tried, in order (see
    :data:`STRATEGIES`); whole_field_max: the most positioners the whole-field
    SCP strategies (:data:`WHOLE_FIELD`) are tried on; simplify: the knot budget
    applied to the verified table (:mod:`planner.simplify`; off by default); warp:
    the per-positioner retiming of the best plan (:mod:`planner.warp`); shorten:
    its paths shortened before that retiming (:mod:`planner.shorten`); catch_up:
    the positioners that end it last re-timed (:mod:`planner.catchup`)."""

    timing: TimingSettings = field(default_factory=TimingSettings)
    schedule: ScheduleSettings = field(default_factory=ScheduleSettings)
    verify: VerifySettings = field(default_factory=VerifySettings)
    simplify: SimplifySettings = field(default_factory=SimplifySettings)
    warp: WarpSettings = field(default_factory=WarpSettings)
    shorten: ShortenSettings = field(default_factory=ShortenSettings)
    catch_up: CatchUpSettings = field(default_factory=CatchUpSettings)
    strategies: tuple[str, ...] = STRATEGIES
    whole_field_max: int = 150

    def __post_init__(self) -> None:
        unknown = [name for name in self.strategies if name not in STRATEGIES]
        if unknown or not self.strategies:
            raise SettingsError("strategies", self.strategies,
                                f"choose from {', '.join(STRATEGIES)}")


@dataclass(frozen=True)
class Unreached:
    positioner: int
    reason: str
    detail: str

    def to_json(self) -> dict[str, object]:
        return {"positioner": self.positioner, "reason": self.reason, "detail": self.detail}


@dataclass(frozen=True)
class Attempt:
    """One strategy's outcome: ok (verified), makespan_s, detail, wall_time_s."""

    strategy: str
    ok: bool
    makespan_s: float
    detail: str
    wall_time_s: float

    def to_json(self) -> dict[str, object]:
        return {"strategy": self.strategy, "verified": self.ok,
                "makespan_s": None if np.isnan(self.makespan_s) else round(self.makespan_s, 6),
                "detail": self.detail, "wall_time_s": round(self.wall_time_s, 6)}


@dataclass(frozen=True)
class PlanResult:
    status: PlanStatus
    table: CommandTable | None
    verification: VerifyResult | None
    strategy: str | None
    unreached: tuple[Unreached, ...]
    targets: int
    lower_bound_s: float
    attempts: tuple[Attempt, ...]
    timings_s: dict[str, float]
    settings: PlanSettings
    simplified: SimplifyResult | None = None

    @property
    def makespan_s(self) -> float:
        return self.table.makespan_s if self.table is not None else float("nan")

    def report(self, scenario: Scenario, unreached_limit: int = 1000) -> dict[str, object]:
        """The ``report.json`` document (``fiberpos-report/1``)."""
        ver = self.verification
        mk = self.makespan_s
        return {
            "format": "fiberpos-report/1", "planner_version": __version__,
            "scenario": scenario.name, "positioners": scenario.n,
            "status": self.status.value,
            "complete": self.status is PlanStatus.COMPLETE,
            "targets": self.targets, "reached": self.targets - len(self.unreached),
            "unreached": [u.to_json() for u in self.unreached[:unreached_limit]],
            "unreached_count": len(self.unreached), "strategy": self.strategy,
            "makespan_s": None if np.isnan(mk) else round(mk, 6),
            "lower_bound_s": round(self.lower_bound_s, 6),
            "makespan_over_bound": (None if np.isnan(mk) or self.lower_bound_s <= 0
                                    else round(mk / self.lower_bound_s, 4)),
            "min_clearance_mm": None if ver is None else round(ver.min_clearance_mm, 6),
            "knots": None if self.table is None else int(self.table.knot_counts.sum()),
            "verification": None if ver is None else ver.to_json(limit=20),
            "attempts": [a.to_json() for a in self.attempts],
            "simplification": (None if self.simplified is None
                               else self.simplified.to_json(self.settings.simplify)),
            "timings_s": {k: round(v, 6) for k, v in self.timings_s.items()},
            "settings": {"dt_s": self.settings.timing.dt_s,
                         "limit_margin": self.settings.timing.limit_margin,
                         "strategies": list(self.settings.strategies),
                         "whole_field_max": self.settings.whole_field_max,
                         "simplify": asdict(self.settings.simplify),
                         "warp": asdict(self.settings.warp),
                         "schedule": asdict(self.settings.schedule),
                         "verify": {k: getattr(self.settings.verify, k)
                                    for k in self.settings.verify.__dataclass_fields__}},
        }


def write_plan(result: PlanResult, scenario: Scenario, folder: str | Path, *,
               scenario_file: str | Path | None = None, formats: tuple[str, ...] = (),
               force: bool = False) -> dict[str, object]:
    """Write the plan folder whole, or not at all: ``commands.csv``, ``report.json``,
    ``manifest.json`` (the scenario file's and the table's sha256, the settings, the
    verification) and the table in each of ``formats`` (see ``export.FORMAT_FILES``).

    The folder is built as a temporary sibling and renamed into place, so no file of an
    earlier plan ever sits beside the new table; an existing non-empty ``folder`` is
    refused unless ``force``, which replaces it as a whole. Returns the report. Misuse
    (no verified table) raises ``ValueError``."""
    if result.table is None or result.verification is None or not result.verification.ok:
        raise ValueError("write_plan: the plan has no verified table")
    claim_output(folder, force)
    report = result.report(scenario)
    with atomic_dir(folder) as tmp:
        write_commands(result.table, tmp / "commands.csv")
        atomic_write_json(tmp / "report.json", report)
        for fmt in dict.fromkeys(formats):
            if FORMAT_FILES[fmt] != "commands.csv":
                export_table(result.table, fmt, tmp / FORMAT_FILES[fmt])
        source = None if scenario_file is None else Path(scenario_file).resolve()
        manifest = Manifest(
            scenario_name=scenario.name, scenario_path=None if source is None else str(source),
            scenario_sha256=None if source is None else file_sha256(source),
            table_file="commands.csv", table_sha256=file_sha256(tmp / "commands.csv"),
            planner_version=__version__, verified=True,
            settings=asdict(result.settings), verification=result.verification.to_json(limit=0))
        atomic_write_json(tmp / MANIFEST_FILE, manifest.to_json())
    return report


def resolve_goals(scenario: Scenario, checked: CheckResult,
                  graph: NeighbourGraph) -> tuple[np.ndarray, list[Unreached]]:
    """Goal poses (N, 2) deg: the checked end poses, with every problem resolved by
    leaving positioners at their start pose, each with a reason. An end-pose
    collision is resolved against the lower-priority target (ties: larger id)."""
    pos, ids = scenario.positioners, scenario.positioners.ids
    goal = checked.end_pose.copy()
    unreached: dict[int, Unreached] = {}
    for p in checked.problems:
        if p.kind == "unreachable":
            unreached[p.positioner] = Unreached(p.positioner, "unreachable", p.detail)
    priority = np.full(scenario.n, -1.0)
    priority[scenario.targets.index] = scenario.targets.priority
    row = {int(pid): i for i, pid in enumerate(ids)}
    for _ in range(scenario.n):
        elbow, tip = forward_kinematics(pos, goal)
        clear = pair_clearance(pos, elbow, tip, graph.pairs)
        bad = graph.pairs[clear < 0]
        if not len(bad):
            break
        i, j = int(bad[0, 0]), int(bad[0, 1])
        loser = j if (priority[i], -ids[i]) > (priority[j], -ids[j]) else i
        other = i if loser == j else j
        if np.allclose(goal[loser], scenario.start[loser]):
            loser, other = other, loser  # it is already home: the other one yields
        goal[loser] = scenario.start[loser]
        unreached[int(ids[loser])] = Unreached(int(ids[loser]), "end_collision",
                                               f"end pose collides with positioner "
                                               f"{int(ids[other])}'s (higher priority)")
    for p in checked.problems:
        if p.kind == "fiducial_collision" and p.phase == "end":
            goal[row[p.positioner]] = scenario.start[row[p.positioner]]
            unreached[p.positioner] = Unreached(p.positioner, "end_collision", p.detail)
    has_target = set(int(ids[k]) for k in scenario.targets.index)
    return goal, sorted((u for u in unreached.values() if u.positioner in has_target),
                        key=lambda u: u.positioner)


def plan(scenario: Scenario, settings: PlanSettings | None = None,
         on_stage: Callable[[str], None] | None = None) -> PlanResult:
    """Plan ``scenario``; see the module docstring. ``on_stage(name)`` is called as
    each stage (check, a strategy, its verification, simplify) begins."""
    st = settings or PlanSettings()
    stage = on_stage or (lambda name: None)
    stage("check")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    checked = check(scenario, graph)
    start_problems = [p for p in checked.problems if p.kind == "start_collision"
                      or (p.kind == "fiducial_collision" and p.phase == "start")]
    goal, unreached = resolve_goals(scenario, checked, graph)
    timings["check"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    bound = lower_bound_s(pos, scenario.start, goal)
    timings["lower_bound"] = time.perf_counter() - t1
    attempts: list[Attempt] = []
    best: tuple[CommandTable, VerifyResult, str] | None = None
    partial = None      # a verified table that leaves some positioners short of their goals
    if start_problems:
        attempts.append(Attempt("none", False, float("nan"),
                                f"start poses collide ({len(start_problems)} problems)", 0.0))
    # Work shared between strategies: the lower bound, the CAPF warm start.
    cache: dict[str, object] = {"lower_bound_s": bound}
    crossings = straight_crossings(scenario, graph, goal, st) \
        if not start_problems and _large_and_unfolded(scenario, st) else 0.0
    staged_first = crossings > STAGED_CROSSINGS
    for name in ([] if start_problems else strategy_order(scenario, st, crossings)):
        if best is not None and not _worth_more(scenario, st, best[0], bound, best[2], name):
            continue
        if best is None and partial is not None and staged_first:
            break   # the schedule from such a start leaves more (see strategy_order)
        if name == "scheduled-reseeded" and scenario.n > RESEED_MAX:
            continue
        if name in WHOLE_FIELD and scenario.n > st.whole_field_max:
            attempts.append(Attempt(name, False, float("nan"), f"skipped: {scenario.n} "
                                    f"positioners > whole_field_max {st.whole_field_max}", 0.0))
            continue
        ts = time.perf_counter()
        stage(name)
        table, detail = _STRATEGY[name](scenario, graph, goal, st, cache)
        tv = time.perf_counter()
        timings[name] = tv - ts
        if table is None:
            attempts.append(Attempt(name, False, float("nan"), detail, tv - ts))
            continue
        table = table.as_written()      # what is verified is what the file holds
        stage(f"verify {name}")
        result = verify(scenario, table, st.verify)
        timings[f"verify_{name}"] = time.perf_counter() - tv
        short = _short_of_goal(scenario, table, goal)
        ok = result.ok and not len(short)
        attempts.append(Attempt(name, ok, table.makespan_s, detail + (
            "" if ok else f"; verified, but {len(short)} positioners end short of their goals"
            if result.ok else f"; verification failed: {len(result.violations)} violations"),
            time.perf_counter() - ts))
        if ok and (best is None or table.makespan_s < best[0].makespan_s):
            best = (table, result, name)
        elif result.ok and not ok and (partial is None or len(short) < len(partial[3])):
            partial = (table, result, name, short)
    if best is None and partial is not None:   # the verified plan that reaches most
        best = partial[:3]
        unreached = _left_short(scenario, partial[2], partial[3], unreached)
    grid = None if best is None else _warp_grid(st, best[0], bound, pos.ids)
    if grid is not None:
        ts = time.perf_counter()
        stage("warp")
        best, attempt = _warped(scenario, graph, st, best, grid, bound)
        attempts.append(attempt)
        timings["warp"] = time.perf_counter() - ts
    if best is not None and _catching_up(st, best[0], bound, pos.ids):
        ts = time.perf_counter()
        stage("catch-up")
        best, attempt = _caught_up(scenario, graph, st, best, bound)
        attempts.append(attempt)
        timings["catch_up"] = time.perf_counter() - ts
    simplified = None
    if best is not None and st.simplify.active:
        ts = time.perf_counter()
        stage("simplify")
        simplified = simplify(scenario, best[0], st.simplify, st.verify)
        timings["simplify"] = time.perf_counter() - ts
        attempts.append(Attempt("simplify", simplified.ok, simplified.makespan_after_s,
                                f"{simplified.knots_before} -> {simplified.knots_after} "
                                f"knots: {simplified.detail}", timings["simplify"]))
        best = (simplified.table, simplified.verification, best[2]) if simplified.ok else None
    timings["total"] = time.perf_counter() - t0
    if best is None:
        return PlanResult(PlanStatus.NO_PLAN, None, None, None, tuple(unreached),
                          scenario.targets.m, bound, tuple(attempts), timings, st, simplified)
    status = PlanStatus.COMPLETE if not unreached else PlanStatus.INCOMPLETE
    return PlanResult(status, best[0], best[1], best[2], tuple(unreached), scenario.targets.m,
                      bound, tuple(attempts), timings, st, simplified)


def _catching_up(st: PlanSettings, table: CommandTable, bound: float, ids: np.ndarray
                 ) -> bool:
    """Whether the verified ``table`` gets its latecomers caught up: over
    ``st.catch_up.min_ratio`` times the ``bound`` (s), rows in the order of ``ids``."""
    return (st.catch_up.active and table.makespan_s > st.catch_up.min_ratio * bound
            and np.array_equal(table.ids, ids))


def _caught_up(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings,
               best: tuple[CommandTable, VerifyResult, str], bound: float
               ) -> tuple[tuple[CommandTable, VerifyResult, str], Attempt]:
    """``best`` (table, verification, strategy) with its latecomers caught up
    (:func:`planner.catchup.catch_up`, which verifies each tier's whole table
    and keeps it only if it verifies), where that ends sooner; and the
    attempt's record."""
    ts = time.perf_counter()
    # Knots no further apart than the schedule's (DESI's fast arms: 0.02 s).
    settings = replace(st.catch_up, dt_s=schedule_dt(scenario.positioners, st.catch_up.dt_s),
                       fine_dt_s=schedule_dt(scenario.positioners, st.catch_up.fine_dt_s))
    with Workers(st.schedule.workers) as pool:
        result = catch_up(scenario, graph, best[0], settings, st.verify, pool, bound)
    detail = f"{result.qps} QPs; {result.detail}"
    if result.verification is not None and result.table.makespan_s < best[0].makespan_s:
        return ((result.table, result.verification, best[2]),
                Attempt("catch-up", True, result.table.makespan_s, detail,
                        time.perf_counter() - ts))
    return best, Attempt("catch-up", False, float("nan"), detail, time.perf_counter() - ts)


def _warp_grid(st: PlanSettings, table: CommandTable, bound: float, ids: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """The knot times (K,) s and knots (K, N, 2) deg of the verified ``table``
    where it is to be retimed: a grid (:func:`planner.export.grid_from_table`,
    rows in the order of ``ids``) over ``st.warp.min_ratio`` times the bound;
    else None."""
    if not st.warp.active or table.makespan_s <= st.warp.min_ratio * bound:
        return None
    grid = grid_from_table(table)
    return grid if grid is not None and np.array_equal(table.ids, ids) else None


def _warped(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings,
            best: tuple[CommandTable, VerifyResult, str], grid: tuple[np.ndarray, np.ndarray],
            bound: float) -> tuple[tuple[CommandTable, VerifyResult, str], Attempt]:
    """``best`` (table, verification, strategy), or the shortest retiming of its
    grid (times (K,) s, knots (K, N, 2) deg; :func:`planner.warp.warp`) that
    verifies and ends sooner; and the attempt's record. The grid's own paths
    are retimed, and, where ``st.shorten`` is active and the plan is over its
    ``min_ratio`` times the ``bound`` (s), each of its variants of
    shortened paths within its budget (:func:`planner.shorten.shorten`,
    :func:`planner.shorten.variants_for`), each retiming stopped
    once it is no shorter than ``best``; the variants side by side in
    ``st.schedule.workers`` processes (:func:`_warp_variant`; moons-batch2-1006:
    three variants, one of them shortening and retiming the grid alone at
    1-1.7 cores). Which ends soonest varies from
    field to field and is not the one with the shortest paths: a path laid
    evenly over the grid's knots moves in more of them, next to more of its
    neighbours' moves, which it then keeps pace with (on their grids planned
    without the retiming, before ``rest_ends``: random-start MOONS 300, seed 1,
    1.553x the bound retimed as planned, 1.567x with the three layouts, 1.548x
    with the early one; moons-batch2-1006 1.889x, 1.714x, 1.733x)."""
    ts = time.perf_counter()
    far = best[0].makespan_s > st.shorten.min_ratio * bound
    variants = [()] + list(variants_for(st.shorten, *grid[1].shape[:2]) if far else ())
    limit = best[0].makespan_s
    with Workers(st.schedule.workers) as pool:
        # The last variants (more layouts) take longest: they go first (1006: the
        # three layouts 7.5 s of one core, the grid's own paths and "early" 5.5 s).
        # Each builds its problem in as many threads (one variant may be left alone).
        outcomes = run_all(pool, _warp_variant, [(scenario, graph, grid, st, layouts, limit,
                                                  st.schedule.workers)
                                                 for layouts in variants[::-1]])[::-1]
    runs = [(name, r, r.converged and r.makespan_s < limit) for name, r in outcomes]
    details = [f"{name}: {best[0].makespan_s:.2f} -> {r.makespan_s:.2f} s in {r.rounds} rounds"
               + ("" if ok else " (not kept)") for name, r, ok in runs]
    detail = f"tick {st.warp.tick_s * 1000:g} ms; " + "; ".join(details)
    for name, result, _ in sorted((run for run in runs if run[2]),
                                  key=lambda run: run[1].makespan_s):
        checked = verify(scenario, result.table, st.verify)
        if checked.ok:
            return ((result.table, checked, best[2]),
                    Attempt("warp", True, result.makespan_s, detail + f"; kept: {name}",
                            time.perf_counter() - ts))
        detail += f"; {name}: verification failed ({len(checked.violations)} violations)"
    return best, Attempt("warp", False, float("nan"), detail, time.perf_counter() - ts)


def _warp_variant(scenario: Scenario, graph: NeighbourGraph, grid: tuple[np.ndarray, np.ndarray],
                  st: PlanSettings, layouts: tuple[str, ...], limit_s: float, threads: int
                  ) -> tuple[str, WarpResult]:
    """One variant of :func:`_warped` (runs in a worker process too): grid (times
    (K,) s, knots (K, N, 2) deg) with its paths shortened in ``layouts``
    (:func:`planner.shorten.shorten`; its own paths where there are none),
    retimed (:func:`planner.warp.warp`, stopped at ``limit_s``); its name and
    the retiming."""
    pos = scenario.positioners
    name, q = "own paths", grid[1]
    if layouts:
        short = shorten(pos, graph, scenario.fiducials, *grid, st.shorten, layouts)
        name, q = (f"shortened ({'/'.join(layouts)}: {short.shortcuts} shortcuts, "
                   f"longest path {short.travel_before_s.max():.2f} -> "
                   f"{short.travel_s.max():.2f} s)", short.q)
    return name, warp(pos, graph, q, st.warp, limit_s=limit_s, threads=threads)


#: Makespan (x the lower bound) under which the first verified plan wins. Above it,
#: on fields of at most ``whole_field_max`` positioners (where every strategy
#: takes seconds to a minute or two), the remaining strategies are tried too and
#: the shortest verified plan wins (moons-batch1-0052: refined-blend 2.84x, then
#: scheduled-slack 2.21x); on larger fields, below TAIL_FIELD_MIN, a ``scheduled``
#: plan above it lets ``scheduled-slack`` try (see :func:`_worth_more`).
SHORT_ENOUGH = 1.5


def _worth_more(scenario: Scenario, st: PlanSettings, table: CommandTable,
                bound: float, made_by: str, name: str) -> bool:
    """Whether strategy ``name`` is tried after the verified ``table`` strategy
    ``made_by`` gave: where the table is over SHORT_ENOUGH times the bound, on
    fields of at most ``whole_field_max`` positioners any strategy (but
    ``scheduled-reseeded`` only up to RESEED_MAX); on larger ones below
    TAIL_FIELD_MIN, after a ``scheduled`` plan, ``scheduled-reseeded`` (up to
    RESEED_MAX) and ``scheduled-slack`` (it goes on from that search: on
    sdss5-500-s1, where the window refinement needed twice the grid's speed
    and ``scheduled`` gave 1.71x, it gave 1.25x in 56 s more)."""
    if table.makespan_s <= SHORT_ENOUGH * bound:
        return False
    if name == "scheduled-reseeded" and scenario.n > RESEED_MAX:
        return False
    if scenario.n <= st.whole_field_max:
        return True
    return (scenario.n < TAIL_FIELD_MIN and made_by in ("scheduled", "scheduled-reseeded")
            and name in ("scheduled-reseeded", "scheduled-slack"))


#: A positioner counts as unfolded at the start when its beta is this far (deg) or
#: more below its range maximum (the folded pose).
UNFOLDED_DEG = 10.0
#: Share of unfolded positioners above which, on fields too large for the
#: whole-field strategies, ``staged`` is tried right after ``direct``.
UNFOLDED_SHARE = 0.5


def strategy_order(scenario: Scenario, st: PlanSettings, crossings: float = np.inf
                   ) -> tuple[str, ...]:
    """The strategies of ``st`` in the order tried. On a field too large for the
    whole-field strategies whose positioners mostly start unfolded, where the
    straight moves cross in more than STAGED_CROSSINGS pairs per positioner
    (``crossings``: :func:`straight_crossings`), ``staged``
    comes right after ``direct``: from such a start the schedule leaves more
    conflicts than the window refinement removes (moons-batch1-0234: 32 pairs
    left, ``scheduled`` and ``scheduled-slack`` failed after 562 s), while the
    retract and the extend each start folded, where the schedule is at its best.
    On such a field a ``staged`` plan that leaves some positioners short of their
    goals also ends the search."""
    order = st.strategies
    if "staged" not in order or not _large_and_unfolded(scenario, st) \
            or crossings <= STAGED_CROSSINGS:
        return order
    rest = [name for name in order if name != "staged"]
    at = 1 if rest[:1] == ["direct"] else 0
    return tuple(rest[:at] + ["staged"] + rest[at:])


#: Pairs per positioner whose straight joint-space moves cross, above which a
#: large field that starts unfolded is ``staged`` right after ``direct`` (see
#: :func:`strategy_order`). From random starts: MOONS, SDSS-V and next-gen
#: fields 0.74-0.83 (the batches 0.76-0.83); DESI 0.05 and PFS 0.16 (300
#: positioners, seed 3), whose small arms leave their schedule little to
#: untangle: ``scheduled`` plans them at 1.004x and 1.005x in under a second,
#: where ``staged`` (everybody folds, then goes out) gave 1.733x and 1.295x.
STAGED_CROSSINGS = 0.3


def straight_crossings(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                       st: PlanSettings) -> float:
    """Neighbour pairs per positioner whose arms cross somewhere along the straight
    joint-space moves from the start to ``goal`` (N, 2) deg (``direct``'s motion,
    at its knots and midpoints)."""
    if not scenario.n or not len(graph.pairs):
        return 0.0
    _, q = synchronous_segment(scenario.positioners, scenario.start, goal, st.timing)
    crossed = np.zeros(len(graph.pairs), dtype=bool)
    for k0 in _chunk_starts(q):     # (as :func:`straight_overlap`, over every chunk)
        crossed |= _chunk_crossed(scenario.positioners, q, graph.pairs, int(k0))
    return float(crossed.sum()) / scenario.n


def _large_and_unfolded(scenario: Scenario, st: PlanSettings) -> bool:
    """Whether the field has more than ``whole_field_max`` positioners, more than
    UNFOLDED_SHARE of them unfolded at the start."""
    beta_max = scenario.positioners.beta_range[:, 1]
    unfolded = float(np.mean(scenario.start[:, 1] < beta_max - UNFOLDED_DEG)) if scenario.n else 0.0
    return scenario.n > st.whole_field_max and unfolded > UNFOLDED_SHARE


def _short_of_goal(scenario: Scenario, table: CommandTable, goal: np.ndarray) -> np.ndarray:
    """Rows of the positioners whose last knot in ``table`` is not their goal."""
    last = table.q_deg[table.offsets[1:] - 1]
    order = np.argsort(table.ids)
    ids_sorted = table.ids[order]
    rows = order[np.searchsorted(ids_sorted, scenario.positioners.ids)]
    return _unreached_rows(last[rows], goal)


def _left_short(scenario: Scenario, strategy: str, short: np.ndarray,
                unreached: list[Unreached]) -> list[Unreached]:
    """``unreached`` and the positioners with targets that the verified plan of
    ``strategy`` leaves short of their goals (``no_path``)."""
    has_target = np.zeros(scenario.n, dtype=bool)
    has_target[scenario.targets.index] = True
    known = {u.positioner for u in unreached}
    ids = scenario.positioners.ids
    more = [Unreached(int(ids[i]), "no_path", f"no strategy found a verified plan that reaches "
                      f"it; the {strategy} plan leaves it short of its target")
            for i in short if has_target[i] and int(ids[i]) not in known]
    return sorted(unreached + more, key=lambda u: u.positioner)


def _direct(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
            st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    pos = scenario.positioners
    times, q = synchronous_segment(pos, scenario.start, goal, st.timing)
    # Arms that overlap at a knot or halfway between (the motors interpolate
    # linearly) fail verification for sure: no need to run it.
    found = straight_overlap(pos, q, graph.pairs)
    if found is not None:
        return None, (f"straight joint-space moves: {found[1]} pairs overlap near "
                      f"t = {times[found[0]]:.2f} s")
    return table_from_grid(pos.ids, times, q), "straight joint-space moves"


#: Knots per chunk of :func:`straight_overlap`.
OVERLAP_CHUNK = 8


def straight_overlap(pos: Positioners, q: np.ndarray, pairs: np.ndarray) -> tuple[int, int] | None:
    """Where arms of ``pairs`` overlap at a knot of q (K, N, 2) deg or halfway
    between: (a knot near there, the pairs overlapping in its chunk of knots), or
    None. Chunks are searched from the middle of the motion out (straight moves
    meet mid-way, and a 10,000-positioner field is then told in a second)."""
    if not len(pairs):
        return None
    starts = _chunk_starts(q)
    for k0 in starts[np.argsort(np.abs(starts + OVERLAP_CHUNK / 2 - len(q) / 2), kind="stable")]:
        crossed = _chunk_crossed(pos, q, pairs, int(k0))
        if crossed.any():
            return int(k0), int(crossed.sum())
    return None


def _chunk_starts(q: np.ndarray) -> np.ndarray:
    """First knots of the chunks of OVERLAP_CHUNK intervals of q (K, N, 2) deg."""
    return np.arange(0, max(len(q) - 1, 1), OVERLAP_CHUNK)


def _chunk_crossed(pos: Positioners, q: np.ndarray, pairs: np.ndarray, k0: int) -> np.ndarray:
    """(P,) bool: ``pairs`` whose arms overlap in grid q (K, N, 2) deg at a knot
    of the chunk from knot k0, or halfway between two."""
    return (clearances(pos, q[k0:k0 + OVERLAP_CHUNK + 1], pairs) < 0).any(axis=0)


#: Joint motion (deg) between knots of the refinement's warm start, at most.
WARM_STEP_DEG = 8.0
#: Joint motion (deg) between knots of the straight-line warm start (a fine grid
#: gives the SCP room to bend the lines: 8 deg failed where 2 deg succeeded).
STRAIGHT_STEP_DEG = 2.0
#: Knot counts of the refinement grid, at least / at most.
MIN_KNOTS, MAX_KNOTS = 40, 400


def warm_start(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
               rollout_t_max_s: float = 60.0) -> np.ndarray:
    """(K, N, 2) deg: a CAPF rollout towards ``goal`` resampled to K knots (K so that
    no joint moves more than WARM_STEP_DEG between knots), with every positioner
    that did not converge drifting smoothly onto its goal over the whole grid."""
    fs = FieldSettings.from_parameters(scenario.parameters)
    rs = RolloutSettings(t_max_s=rollout_t_max_s, give_up_s=15.0)
    problem = build_rollout(scenario, fs, rs, graph=graph, goal=goal)
    traj = run_rollout(problem, rs).q                                   # (T, N, 2)
    steps = np.abs(np.diff(traj, axis=0)).max(axis=(1, 2)).sum()
    k_count = int(np.clip(np.ceil(steps / WARM_STEP_DEG) + 2, MIN_KNOTS, MAX_KNOTS))
    idx = np.linspace(0, len(traj) - 1, k_count)
    lo = np.floor(idx).astype(int)
    hi = np.minimum(lo + 1, len(traj) - 1)
    w = (idx - lo)[:, None, None]
    q = (1 - w) * traj[lo] + w * traj[hi]
    s = np.linspace(0.0, 1.0, k_count)
    smooth = (3 * s**2 - 2 * s**3)[:, None, None]
    q = q + smooth * (goal - q[-1])[None]
    rng = scenario.positioners.joint_range
    q = np.clip(q, rng[None, :, :, 0], rng[None, :, :, 1])
    q[0], q[-1] = scenario.start, goal
    return q


def straight_start(scenario: Scenario, goal: np.ndarray, k_count: int) -> np.ndarray:
    """(K, N, 2) deg: every positioner on its straight joint-space line, K knots."""
    s = np.linspace(0.0, 1.0, k_count)[:, None, None]
    q = scenario.start[None] + s * (goal - scenario.start)[None]
    q[-1] = goal
    return q


def _rolled(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
            cache: dict) -> np.ndarray:
    if "rollout" not in cache:
        cache["rollout"] = warm_start(scenario, graph, goal)
    return cache["rollout"]


def _refined(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
             st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    return _refine_from(scenario, graph, goal, st, _rolled(scenario, graph, goal, cache),
                        "CAPF warm start")


def _refined_blend(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                   st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    rolled = _rolled(scenario, graph, goal, cache)
    blend = 0.5 * (rolled + straight_start(scenario, goal, len(rolled)))
    return _refine_from(scenario, graph, goal, st, blend, "half CAPF, half straight warm start")


def _refined_straight(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                      st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    steps = np.abs(goal - scenario.start).max(initial=0.0)
    k_count = int(np.clip(np.ceil(steps / STRAIGHT_STEP_DEG) + 2, MIN_KNOTS, MAX_KNOTS))
    return _refine_from(scenario, graph, goal, st, straight_start(scenario, goal, k_count),
                        "straight-line warm start")


def _refine_from(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                 st: PlanSettings, q0: np.ndarray, label: str
                 ) -> tuple[CommandTable | None, str]:
    grid, detail = _refine_grid(scenario.positioners, graph, q0, st)
    if grid is None:
        return None, detail
    return table_from_grid(scenario.positioners.ids, *grid), f"{label}, {detail}"


def _refine_grid(pos: Positioners, graph: NeighbourGraph, q0: np.ndarray, st: PlanSettings
                 ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """Warm start q0 (K, N, 2) deg refined (:func:`planner.refine.refine`) and
    timed to the limits: knot times (K,) s and knots, or None where collisions
    are left; and the detail."""
    result = refine(pos, graph, q0)
    if result.min_clearance_mm < 0:  # (margins not quite met are for verify() to judge)
        return None, (f"refinement left collisions (min clearance {result.min_clearance_mm:.3f} "
                      f"mm after {result.iterations} QPs on groups of {list(result.groups)[:10]})")
    times = knot_times(pos, result.q, st.timing.limit_margin)
    return (times, result.q), (f"{result.iterations} QPs on {len(result.groups)} groups, "
                               f"{len(result.q)} knots")


def _schedule_detail(r: ScheduleResult) -> str:
    used = np.bincount(r.family, minlength=len(FAMILIES))
    picks = ", ".join(f"{name} {c}" for name, c in zip(FAMILIES, used, strict=True) if c)
    return (f"schedule: {r.iterations} moves, deadline x{r.stretch:g}, "
            f"{len(r.conflicts)} pairs left in conflict ({picks})")


def _scheduled(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
               st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    """The schedule on its own grid. Conflicts it leaves are refined in time
    windows, and then only the intervals where the refined knots break a limit
    get longer (one common time per knot keeps the coordination). On fields of
    TAIL_FIELD_MIN positioners or more, those the refinement leaves in
    collision rest on their starts and are brought home by a tail
    (:func:`_tail`) instead of failing the strategy, after the window tries of
    TAIL_WINDOW_TRIES, and without tightening (on sdss5 5,000 and 10,000 it
    moved nobody that set the makespan: the same plans, 8-16 s later)."""
    tail = scenario.n >= TAIL_FIELD_MIN
    settings = replace(st.schedule, tighten_rows=0) if tail else st.schedule
    # The restart (:func:`_windowed`): not on small fields, whose other tries are
    # cheap next to a schedule (moons-batch1-0052: a failed restart, 22 -> 59 s;
    # swap-2: 1.25x -> 1.35x), and which have the whole-field strategies.
    restart = (lambda: _restart(scenario, graph, goal, st, cache)) if (
        st.whole_field_max < scenario.n <= RESEED_MAX) else None
    return _scheduled_once(scenario, graph, goal, st, settings, cache, tail,
                           TAIL_WINDOW_TRIES if tail else WINDOW_TRIES, quick=not tail,
                           restart=restart)


def _restart(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray, st: PlanSettings,
             cache: dict) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """``scheduled-reseeded``'s grid (knot times (K,) s, knots (K, N, 2) deg, or None)
    and detail, run as ``scheduled``'s restart (and kept in ``cache`` for it)."""
    settings = replace(st.schedule, seed=st.schedule.seed + 1)
    grid, detail, _, _ = _schedule_grid(scenario, graph, scenario.start, goal,
                                        replace(st, schedule=settings), settings,
                                        cache["lower_bound_s"], tries=WINDOW_TRIES[:1],
                                        quick=True)
    cache["restart"] = detail = f"seed {settings.seed}: {detail}"
    return grid, detail


#: Positioners up to which ``scheduled-reseeded`` runs (a fresh search takes
#: about 20 s at 1,000, 45 s at 2,500).
RESEED_MAX = 1000


def _scheduled_reseeded(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                        st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    """``scheduled`` from scratch with the next seed of its random choices: a
    restart of the local search, whose outcome depends on its path (on
    nextgen-200-s2 seed 0 leaves one pair in conflict at every deadline and
    plans at 1.56x in 84 s; seeds 1 and 2 plan at 1.21x in 10 s). Only the
    first window try (at the grid's speed): a restart pays where its schedule
    is nearly clear (on moons-batch1-0106 all three tries failed, 64 s). It
    leaves the search that ``scheduled-slack`` goes on from as it was. Not run
    again where it ran as ``scheduled``'s restart (see :func:`_windowed`)."""
    if "restart" in cache:
        return None, f"ran as the restart of scheduled ({cache['restart']})"
    grid, detail = _restart(scenario, graph, goal, st, cache)
    return (None if grid is None else table_from_grid(scenario.positioners.ids, *grid)), detail


def _scheduled_slack(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                     st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    """The same with the deadlines of RETRY_STRETCH (more room to wait), going on
    from where ``scheduled`` stopped when it ran; on fields of more than
    ``whole_field_max`` positioners, with the rest and tail of ``scheduled``'s
    largest fields."""
    return _scheduled_once(scenario, graph, goal, st,
                           replace(st.schedule, stretch=RETRY_STRETCH), cache,
                           scenario.n > st.whole_field_max, quick=scenario.n < TAIL_FIELD_MIN)


#: Positioners from which ``scheduled`` rests what its window refinement leaves in
#: collision and adds a tail, rather than leave it to ``scheduled-slack``: on
#: sdss5 10,000 the slack schedule got from 26 pairs to 14 at twice the bound in
#: four minutes; on moons 2,500 it got clear, at 2.13x where the tail gave 3.06x.
TAIL_FIELD_MIN = 5000


def _scheduled_once(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
                    st: PlanSettings, settings: ScheduleSettings, cache: dict,
                    tail: bool, tries: tuple | None = None, quick: bool = False,
                    restart: Callable | None = None) -> tuple[CommandTable | None, str]:
    """A schedule, refined and retimed (``tries``: the window tries, default
    WINDOW_TRIES; ``quick``: the quick try first; ``restart``: see
    :func:`_windowed`); with
    ``tail``, positioners the refinement leaves in collision rest on their
    starts and get a tail (:func:`_tail`)."""
    # Go on from the first try's schedule when these deadlines extend its own and it
    # stopped at its last one.
    first = st.schedule.stretch
    previous = cache.get("schedule")
    resume = (previous if previous is not None and previous.stretch == first[-1]
              and settings.stretch[:len(first)] == first else None)
    grid, detail, result, resting = _schedule_grid(
        scenario, graph, scenario.start, goal, st, settings, cache["lower_bound_s"], resume,
        rest=scenario.start if tail else None, tries=tries, quick=quick, restart=restart)
    cache["schedule"] = result
    if grid is None:
        return None, detail
    if len(resting):
        times, q, more = _tail(scenario, graph, st, grid, goal)
        grid, detail = (times, q), f"{detail}; {more}"
    return table_from_grid(scenario.positioners.ids, *grid), detail


def _schedule_grid(scenario: Scenario, graph: NeighbourGraph, start: np.ndarray,
                   goal: np.ndarray, st: PlanSettings, settings: ScheduleSettings,
                   bound_s: float, resume: ScheduleResult | None = None,
                   rest: np.ndarray | None = None, tries: tuple | None = None,
                   part: ScheduleResult | None = None, quick: bool = False,
                   restart: Callable | None = None, smoothing: bool = True
                   ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str, ScheduleResult,
                              np.ndarray]:
    """The schedule from ``start`` to ``goal`` (N, 2) deg as knot times (K,) s and
    angles (K, N, 2) deg, its conflicts refined in windows and the knots retimed
    where a limit broke; its detail; the schedule itself (``resume``: see
    :func:`planner.schedule.schedule`); the rows left resting. ``tries``: the
    window tries (default WINDOW_TRIES). ``part``: a schedule of the whole field
    the search goes on from (``parts`` there), instead of one from scratch.
    ``quick``, ``restart``, ``smoothing``: see :func:`_windowed`. Where refinement
    leaves collisions: None, or with ``rest`` (N, 2) deg, the try that left the
    fewest positioners in collision with those resting on ``rest`` throughout
    (and any that then collide with them, in turn)."""
    none = np.zeros(0, dtype=np.int64)
    pos = scenario.positioners
    settings = replace(settings, dt_s=schedule_dt(pos, settings.dt_s))
    if resume is None and part is None:
        r = schedule_tiled(pos, graph, scenario.fiducials, start, goal, bound_s, settings)
    else:
        r = schedule(pos, graph, scenario.fiducials, start, goal, bound_s, settings, resume,
                     parts=() if part is None else [(np.arange(pos.n), part)])
    went_on = resume if resume is not None else part
    detail = _schedule_detail(r) + f", grid {settings.dt_s:g} s" + (
        "" if went_on is None else f" (went on from x{went_on.stretch:g})")
    # The untangle (pairs it clears need no windows) is kept where it ends no
    # later than the schedule, or clears every pair within QUICK_SLACK of it. A
    # later partial one costs what the windows would have won: on SDSS-V 2,500
    # seed 1 it cleared 3 of 4 pairs, 35.98 -> 36.18 s, and the windows then
    # gave 1.190x, where on all four they gave 1.110x (their grid, tightened,
    # ends before the schedule's); seed 12 of 500 was clear but 3.8% later.
    if not r.converged:
        u = untangle(pos, graph, scenario.fiducials, start, goal, bound_s, r, settings)
        kept = len(u.conflicts) < len(r.conflicts) and (u.times[-1] <= r.times[-1] or (
            u.converged and u.times[-1] <= QUICK_SLACK * r.times[-1]))
        detail += (f"; untangled: {len(u.conflicts)} pairs left, "
                   f"{r.times[-1]:.2f} -> {u.times[-1]:.2f} s" + ("" if kept else ", not kept"))
        r = u if kept else r
    if r.converged:
        return (r.times, r.q), detail, r, none
    tightened = None if not settings.tighten_rows else (
        lambda q: tighten(pos, graph, scenario.fiducials, start, goal, q, bound_s, settings))
    with Workers(settings.workers) as workers:
        grid, more, resting = _windowed(pos, graph, r, st, settings, rest, tries, quick, workers,
                                        tightened, restart, smoothing)
    return grid, detail + more, r, resting


def _window_detail(factor: float, source: str, res, crossed: int) -> str:
    return (f"; windows refined at {factor:g}x the grid's speed from the {source} "
            f"({res.iterations} QPs on groups {list(res.groups)[:10]}, "
            f"min clearance {res.min_clearance_mm:.3f} mm"
            + (f", {crossed} positioners in collision" if crossed else "")
            + f", {res.wall_time_s:.0f} s)")


def _windowed(pos: Positioners, graph: NeighbourGraph, r: ScheduleResult, st: PlanSettings,
              settings: ScheduleSettings, rest: np.ndarray | None, tries: tuple | None,
              quick: bool, workers: Workers,
              tighten: Callable[[np.ndarray], tuple[np.ndarray, int]] | None = None,
              restart: Callable[[], tuple[tuple[np.ndarray, np.ndarray] | None, str]] | None = None,
              smoothing: bool = True
              ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str, np.ndarray]:
    """Schedule r's conflicts refined in windows and its knots retimed (see
    :func:`_schedule_grid`; ``smoothing``: see :func:`_retimed`): the grid (or
    None), the detail, the rows left resting. ``tighten``: the clear refined
    grid's late rows moved earlier before the retiming
    (:func:`planner.schedule.tighten`, which drops the knots after the last
    move). With ``quick``, where the schedule left at most
    QUICK_PAIRS pairs in conflict, the quick try (QUICK_TRY) first, kept if it
    retimes within QUICK_SLACK of the schedule's makespan; else the shorter of
    it and what the tries give (the first of them narrow where it retimed
    within QUICK_FAIR). ``restart``: where the first try leaves
    collisions (and nothing rests), a restart of the search (the grid, or None,
    and its detail) run before the other tries; its grid, where it has one, is
    kept (or the quick try's, if shorter): on nextgen-200-s2 the 2x tries took
    47 s for 1.49x the bound, where the restart with the next seed took 8 s for
    1.21x."""
    none = np.zeros(0, dtype=np.int64)
    step = pos.vmax * settings.limit_margin * settings.dt_s
    refine_st = RefineSettings(margin_mm=settings.margin_mm, eps=WINDOW_EPS)

    def retime(q: np.ndarray, factor: float) -> tuple[np.ndarray, np.ndarray, str]:
        q, moved = tighten(q) if tighten is not None else (q, 0)    # (maybe fewer knots)
        times, q, more = _retimed(pos, graph, q, np.diff(r.times)[:len(q) - 1], factor, step,
                                  settings, st.timing.limit_margin, refine_st, workers,
                                  smoothing)
        return times, q, (f"; {moved} late positioners moved earlier" if moved else "") + more
    detail, fallback, narrow_first = "", None, False
    if quick and len(r.conflicts) <= QUICK_PAIRS:
        fallback, detail = _quick_try(pos, graph, r, refine_st, step, retime, workers)
        if fallback is not None and fallback[0][-1] <= QUICK_SLACK * r.times[-1]:
            return fallback, detail + "; knots retimed", none
        narrow_first = fallback is not None and fallback[0][-1] <= QUICK_FAIR * r.times[-1]
        detail += "" if fallback is None else (
            f"; knots retimed ({fallback[0][-1]:.2f} s, over {QUICK_SLACK:g}x the "
            f"schedule's {r.times[-1]:.2f} s)")
    knots = {"schedule": (r.q, None)}     # where a try starts: (knots, their clearances)
    tried = []
    resting = none
    for attempt, (factor, source, patience) in enumerate(tries or WINDOW_TRIES):
        patience = "narrow" if attempt == 0 and narrow_first else patience
        res = refine_windows(pos, graph, knots[source][0], refine_st,
                             pad=WINDOW_PAD, step_max=factor * step, workers=workers,
                             clear=knots[source][1], **_patience(patience))
        knots["last try"] = (res.q, res.clearance)
        knots.setdefault("first try", knots["last try"])
        crossed = len(_crossed(graph, res.clearance))
        detail += _window_detail(factor, source, res, crossed)
        final = res.q
        if res.min_clearance_mm >= 0:
            break
        if rest is not None:
            tried.append((crossed, attempt, factor, res.q, res.clearance))
        elif attempt == 0 and restart is not None:
            grid, more = restart()
            detail += f"; restart: {more}"
            if grid is not None:
                if fallback is not None and fallback[0][-1] <= grid[0][-1]:
                    return fallback, detail + "; the quick try kept", none
                return grid, detail, none
    else:
        if fallback is not None:
            return fallback, detail + "; the quick try kept", none
        if rest is None:
            return None, detail, none
        _, _, factor, final, clear = min(tried, key=lambda t: t[:2])
        final, resting = _resting(pos, graph, final, rest, clear)
        detail += (f"; {len(resting)} positioners left resting (the {factor:g}x try's "
                   f"knots): {pos.ids[resting][:20].tolist()}")
    times, q, more = retime(final, factor)
    if fallback is not None and fallback[0][-1] < times[-1]:
        return fallback, detail + more + f" ({times[-1]:.2f} s); the quick try kept", none
    return (times, q), detail + more + "; knots retimed", resting


def _patience(patience: str) -> dict[str, object]:
    """refine_windows' arguments for a window try's patience (see WINDOW_TRIES)."""
    narrow = {"rounds": 1, "widen": 0} if patience == "narrow" else {}
    return {"hasty": patience != "patient", "patient_last": patience != "hasty throughout",
            **narrow}


def _quick_try(pos: Positioners, graph: NeighbourGraph, r: ScheduleResult,
               refine_st: RefineSettings, step: np.ndarray, retime: Callable, workers: Workers
               ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """The quick try (QUICK_TRY x the grid's ``step`` from schedule r, narrow:
    hasty, one round, no group widened: on nextgen-200-s2's restart, widened groups of 22
    took 18 s where the 1x try then got clear in 3 s), retimed: times (K,) s and
    knots (K, N, 2) deg, or None where it leaves collisions; and its detail."""
    res = refine_windows(pos, graph, r.q, refine_st, pad=WINDOW_PAD,
                         step_max=QUICK_TRY * step, workers=workers, **_patience("narrow"))
    detail = _window_detail(QUICK_TRY, "schedule", res, len(_crossed(graph, res.clearance)))
    if res.min_clearance_mm < 0:
        return None, detail
    times, q, more = retime(res.q, QUICK_TRY)
    return (times, q), detail + more


def _crossed(graph: NeighbourGraph, clear: np.ndarray) -> np.ndarray:
    """Rows in collision somewhere, given the clearances (2K - 1, P) mm of
    ``graph.pairs`` at a grid's knots and midpoints (see :func:`clearances`)."""
    return np.unique(graph.pairs[(clear < 0).any(axis=0)])


def _resting(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, rest: np.ndarray,
             clear: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Grid q (K, N, 2) deg with the rows in collision resting on ``rest`` (N, 2)
    deg throughout, and any that then collide with them too, in turn; and those
    rows. (Everyone resting on ``rest`` is clear: it is a phase's start or end.)
    ``clear``: q's clearances (:func:`clearances` of ``graph.pairs``), if known;
    after each turn only the pairs of the rows that came to rest are measured
    again (moons-batch2-1006's retract: 2.4 s of the whole field's, turn
    after turn)."""
    q = q.copy()
    clear = clearances(pos, q, graph.pairs) if clear is None else clear.copy()
    resting = np.zeros(pos.n, dtype=bool)
    for _ in range(pos.n):
        rows = _crossed(graph, clear)
        if not len(rows):
            break
        resting[rows] = True
        q[:, rows] = rest[rows][None]
        moved = np.isin(graph.pairs, rows).any(axis=1)
        clear[:, moved] = clearances(pos, q, graph.pairs[moved])
    return q, np.flatnonzero(resting)


def _retimed(pos: Positioners, graph: NeighbourGraph, q: np.ndarray, h0: np.ndarray,
             factor: float, step: np.ndarray, settings: ScheduleSettings, margin: float,
             refine_st: RefineSettings, workers: Workers | None = None,
             smoothing: bool = True) -> tuple[np.ndarray, np.ndarray, str]:
    """Knot times (K,) s and knots (K, N, 2) deg of the clear refined grid q, the
    schedule's intervals h0 (K-1,) s the shortest allowed. First, where its
    joint steps were allowed ``factor`` times the grid's full-speed ``step``
    (N, 2) deg and that is more than 1, the fast positioners slowed
    (:func:`planner.speedup.slow_down`); then, with ``smoothing``, knots that
    break the acceleration limits at the grid's spacing smoothed
    (:func:`planner.speedup.smooth`, ``workers`` as there); each kept if it
    retimes shorter. Also the detail of what was done. Without ``smoothing``
    (a grid that the per-positioner retiming, :mod:`planner.warp`, times
    again: it takes only the paths, and the limits at the grid's spacing are
    not its), the slowed paths are still worth it: a 2x try's refined
    positioners run ahead of their neighbours, and the retiming has to move
    them together (moons-batch1-0234, a narrow 1x try, then 2x: 2.303x
    without the slow-down, 2.094x with it)."""
    times = knot_times(pos, q, margin, h0=h0)
    detail = ""
    if factor > 1.0:    # faster than the grid: slow down where clearance allows
        slow, slowed, qps = slow_down(pos, graph, q, step, refine_st, workers=workers)
        slow_times = knot_times(pos, slow, margin, h0=h0)
        detail += (f"; {slowed} positioners slowed towards the grid's speed ({qps} QPs, "
                   f"{times[-1]:.2f} -> {slow_times[-1]:.2f} s)")
        if slow_times[-1] < times[-1]:   # (the acceleration limits might still stretch it)
            q, times = slow, slow_times
    if not smoothing:
        return times, q, detail
    # Where the refined knots break the acceleration limits at the grid's spacing,
    # retiming stretches the intervals around them for everyone: smooth them first.
    accel = pos.amax * settings.limit_margin * settings.dt_s ** 2
    smoothed, rough, qps = smooth(pos, graph, q, accel, step, refine_st, workers=workers)
    if rough:
        smooth_times = knot_times(pos, smoothed, margin, h0=h0)
        detail += (f"; {rough} positioners smoothed to the acceleration limits ({qps} QPs, "
                   f"{times[-1]:.2f} -> {smooth_times[-1]:.2f} s)")
        if smooth_times[-1] < times[-1]:
            q, times = smoothed, smooth_times
    return times, q, detail


#: Largest motion of a beta arm between schedule samples, in buffers (the schedule
#: checks clearances at its samples; the verifier also checks between them).
SAMPLE_TRAVEL_BUFFERS = 1.0


def schedule_dt(pos: Positioners, dt_s: float) -> float:
    """The schedule's grid step (s): ``dt_s``, or shorter (a multiple of 1 ms) where
    a beta arm at full speed would move by more than SAMPLE_TRAVEL_BUFFERS of its
    buffer between samples (DESI's 176 deg/s arms: 0.02 s)."""
    travel = ((pos.l_alpha + pos.l_beta) * pos.vmax[:, 0] + pos.l_beta * pos.vmax[:, 1]) * DEG
    fits = float(np.min(SAMPLE_TRAVEL_BUFFERS * pos.buffer / np.maximum(travel, 1e-12),
                        initial=dt_s))
    return dt_s if fits >= dt_s else max(1e-3, np.floor(fits * 1000.0) / 1000.0)


#: ``staged``'s folded pose turns alpha against beta by this fraction of beta's
#: fold (within alpha's range), so that the tip heads for the centre instead of
#: sweeping sideways into the neighbours (exactly so for equal arms). With
#: alpha held, 225 of moons-batch2-1006's 1,006 positioners cannot fold
#: whatever a neighbour does (at its start, folded or folding), 125 so
#: (``analysis/fold_alone.py``); the plans: 1006 2.190x -> 2.102x, 0773
#: 1.974x -> 1.668x, 0481 1.850x -> 1.693x, 0250 2.156x -> 1.716x, 0234
#: 2.136x -> 1.947x, every one planned faster (0773 55 -> 38 s, 0481 56 -> 15
#: s). At 0.75: 1006 1.928x, but 0773 2.004x in 96 s.
TUCK = 0.5


def folded_pose(scenario: Scenario) -> np.ndarray:
    """(N, 2) deg: every positioner with beta folded (its range maximum, where
    the arm fits inside its own cell) and alpha turned from its start against
    beta's fold by TUCK of it, within alpha's range."""
    pos = scenario.positioners
    fold = scenario.start.copy()
    fold[:, 1] = pos.beta_range[:, 1]
    fold[:, 0] = np.clip(scenario.start[:, 0] - TUCK * (fold[:, 1] - scenario.start[:, 1]),
                         pos.joint_range[:, 0, 0], pos.joint_range[:, 0, 1])
    return fold


def _staged(scenario: Scenario, graph: NeighbourGraph, goal: np.ndarray,
            st: PlanSettings, cache: dict) -> tuple[CommandTable | None, str]:
    """Retract, then extend: a schedule from the folded pose to the start, played
    backwards (everybody folds), then one from the folded pose to the goal. Both
    start folded, where the schedule is at its best; the makespan is the sum.
    The two run side by side (:func:`_retract`): the retract in one worker
    process without workers of its own for its search and windows, the extend
    with ``st.schedule.workers``. The two phases fill two cores already; with
    a pool of its own, the retract had the extend's search share them with
    three other processes (moons-batch2-1006: that search took 34 s alone, 42
    s so; the plan 60 -> 59 s, and 2.270x -> 2.190x, the retract's search
    without the side-by-side searches of its lattice moves). Its plan is then
    the one a single worker gives. Its tail, last, refines its three warm
    starts side by side in ``st.schedule.workers`` processes of its own (the
    same tail: they are independent), when the extend is mostly done
    (moons-batch2-1006, the retract on the critical path once the extend's
    search took 30 s: 53.0-55.4 -> 50.8-52.0 s, the same plan).
    Where a phase's refinement
    leaves positioners in collision, they rest where the phase starts them (on
    their starts, or folded; see :func:`_schedule_grid`). The retract's get a
    tail of their own that folds them, with everyone else folded (room that
    the field at its goals does not have: on moons-batch2-1006 its 18 folded in
    30 s of tail, where the tail at the goals took 45 s and the extend had to be
    planned again around them on their starts: the strategy took 112 s for
    100.6 s of motion before the retiming, now 102 s for 87.4 s). The extend's
    get the tail at the goals. If the retract's tail leaves some unfolded, the extend's
    search goes on from where it stopped with them resting on their starts
    (:func:`planner.schedule.rested`), those whose goals they cover ending
    folded (:func:`_clear_ends`), for the tail at the goals to take home."""
    pos = scenario.positioners
    fold = folded_pose(scenario)
    elbow, tip = forward_kinematics(pos, fold)
    if (pair_clearance(pos, elbow, tip, graph.pairs) < 0).any():
        return None, "folded poses collide"
    with Workers(st.schedule.workers) as pool:
        if pool.parallel(2):    # one process, no pool of its own: see above
            alone = replace(st, schedule=replace(st.schedule, workers=1))
            retract = pool.submit(_retract, scenario, graph, alone, fold,
                                  st.schedule.workers).result
        else:
            first = _retract(scenario, graph, st, fold)   # one after the other
            retract = lambda: first            # noqa: E731
        extended = _phase(scenario, graph, st, fold, goal, fold)
        (t_a, q_a), r_detail, unfolded = retract()
    notes = [f"retract: {r_detail}"]
    goal_in = goal
    if len(unfolded):       # they stay on their starts: the extend starts them there
        fold[unfolded] = scenario.start[unfolded]
        goal = goal.copy()
        goal[unfolded] = scenario.start[unfolded]
        goal, waiting = _clear_ends(pos, graph, goal, fold, unfolded)
        notes.append(f"extend went on with {len(unfolded)} positioners left unfolded"
                     + (f" and {len(waiting)} whose goals they cover left folded"
                        if len(waiting) else ""))
        extended = _phase(scenario, graph, st, fold, goal, fold,
                          rested(pos, extended[2], unfolded, scenario.start))
    (t_b, q_b), e_detail, _, _ = extended
    notes.append(f"extend: {e_detail}")
    times, q = joined(pos, (t_a, q_a), (t_b, q_b), st.timing.limit_margin)
    sums = f"retract {t_a[-1]:.2f} s + extend {t_b[-1]:.2f} s"
    times, q, tail = _tail(scenario, graph, st, (times, q), goal_in)
    if tail:
        notes.append(tail)
        sums += f" + tail {times[-1] - t_a[-1] - t_b[-1]:.2f} s"
    return table_from_grid(pos.ids, times, q), "; ".join(notes) + f"; {sums} = {times[-1]:.2f} s"


def _retract(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, fold: np.ndarray,
             tail_workers: int | None = None
             ) -> tuple[tuple[np.ndarray, np.ndarray], str, np.ndarray]:
    """``staged``'s retract (in a worker process, beside the extend): the phase
    from ``fold`` (N, 2) deg to the start played backwards, then a tail
    (:func:`_tail`) that folds those it leaves on their starts (with
    ``tail_workers``, if given, instead of ``st.schedule.workers``). Its grid (knot
    times (K,) s, knots (K, N, 2) deg), detail, and the rows still unfolded at
    its end (resting on their starts throughout)."""
    (t_a, q_a), detail, _, unfolded = _phase(scenario, graph, st, fold, scenario.start,
                                             scenario.start, None, RETRACT_STRETCH,
                                             RETRACT_WINDOW_TRIES)
    times, q = t_a[-1] - t_a[::-1], q_a[::-1]
    if len(unfolded):
        tail_st = st if tail_workers is None else replace(
            st, schedule=replace(st.schedule, workers=tail_workers))
        times, q, tail = _tail(scenario, graph, tail_st, (times, q), fold, "their folded poses")
        detail += f"; retract {tail}"
        unfolded = _unreached_rows(q[-1], fold)
    return (times, q), detail, unfolded


def _clear_ends(pos: Positioners, graph: NeighbourGraph, goal: np.ndarray, rest: np.ndarray,
                fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``goal`` (N, 2) deg where the end poses collide (rows ``fixed`` rest on
    theirs): the other rows of each colliding pair end on ``rest`` (N, 2) deg
    instead, in turn until none collide (or only fixed rows do); and those rows.
    A schedule's goals must be clear of each other: it allows what its ends
    allow, and no refinement can clear it."""
    goal = goal.copy()
    held = np.zeros(pos.n, dtype=bool)
    held[fixed] = True
    for _ in range(pos.n):
        elbow, tip = forward_kinematics(pos, goal)
        rows = np.unique(graph.pairs[pair_clearance(pos, elbow, tip, graph.pairs) < 0])
        rows = rows[~held[rows]]
        if not len(rows):
            break
        held[rows] = True
        goal[rows] = rest[rows]
    held[fixed] = False
    return goal, np.flatnonzero(held)


#: Neighbour hops around the positioners a grid leaves short of their goals that
#: the tail's warm start moves (the rest of the field stays where the grid ends,
#: and the refinement moves only groups in conflict).
TAIL_HOPS = 2


def _tail(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings,
          grid: tuple[np.ndarray, np.ndarray], goal: np.ndarray, aim: str = "their goals"
          ) -> tuple[np.ndarray, np.ndarray, str]:
    """Grid (times (K,) s, knots (K, N, 2) deg) followed, where it leaves
    positioners short of ``goal`` (N, 2) deg, by a tail that brings them home.
    Three warm starts from where the grid ends, for those positioners and
    TAIL_HOPS of neighbours: a CAPF rollout, half of it and half the straight
    lines, the straight lines; each refined with the rest of the field fixed
    there. The shortest clear one is joined on; where none is clear, the same
    with TAIL_HOPS + 1 (none clear: the grid as it is).
    Also the detail ("" if nothing was short; ``aim`` names what ``goal`` is
    in it). On moons-batch2-1006, five
    positioners the schedule left interlocked got home this way where a tail
    schedule got one; four others got home only with three hops."""
    times, q = grid
    short = _unreached_rows(q[-1], goal)
    if not len(short):
        return times, q, ""
    detail = f"tail for {len(short)} positioners short of {aim}"
    for hops in (TAIL_HOPS, TAIL_HOPS + 1):
        best, more = _tail_from(scenario, graph, st, q[-1], goal, short, hops)
        detail += more
        if best is not None:
            times, q = joined(scenario.positioners, (times, q), best, st.timing.limit_margin)
            return times, q, detail
    return times, q, detail + "; not kept"


def _tail_from(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, end: np.ndarray,
               goal: np.ndarray, short: np.ndarray, hops: int
               ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """The shortest clear tail (times (K,) s, knots (K, N, 2) deg, or None) from
    ``end`` (N, 2) deg of rows ``short`` and ``hops`` of neighbours, of the
    three warm starts of :func:`_tail`, refined side by side in
    ``st.schedule.workers`` processes; and its detail."""
    pos = scenario.positioners
    rows = short
    for _ in range(hops):
        rows = graph.with_neighbours(rows)
    local = replace(scenario.subset(rows), start=end[rows])
    rolled = warm_start(local, neighbour_graph(local.positioners, local.fiducials), goal[rows])
    straight = straight_start(local, goal[rows], len(rolled))
    starts = (("CAPF", rolled), ("blend", 0.5 * (rolled + straight)), ("straight", straight))
    detail = f"; {len(rows)} around them ({hops} hops)"
    calls = []
    for _, warm in starts:
        q0 = np.repeat(end[None], len(warm), axis=0)
        q0[:, rows] = warm
        calls.append((pos, graph, q0, st))
    with Workers(st.schedule.workers) as pool:     # independent: side by side
        outcomes = run_all(pool, _refine_grid, calls)
    best = None
    for (label, _), (refined, more) in zip(starts, outcomes, strict=True):
        detail += f"; from the {label} warm start: {more}"
        if refined is not None:
            detail += f" ({refined[0][-1]:.2f} s)"
            if best is None or refined[0][-1] < best[0][-1]:
                best = refined
    return best, detail


def _unreached_rows(end: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Rows whose pose ``end`` (N, 2) deg is not ``goal`` (N, 2) deg."""
    return np.flatnonzero(~np.isclose(end, goal, atol=1e-6).all(axis=1))


def _phase(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, start: np.ndarray,
           goal: np.ndarray, rest: np.ndarray, part: ScheduleResult | None = None,
           stretch: tuple[float, ...] | None = None, tries: tuple | None = None
           ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str, ScheduleResult, np.ndarray]:
    """One phase of ``staged``: the schedule grid from ``start`` to ``goal`` with the
    deadlines ``stretch`` and window tries ``tries`` (default the extend's,
    EXTEND_STRETCH and EXTEND_WINDOW_TRIES; going on from ``part``, if given:
    see :func:`_schedule_grid`),
    positioners it leaves in collision resting on ``rest``; its detail; the
    schedule; the rows left resting (runs in a worker process too). Without
    pair and cluster moves: on moons-batch2-1006 they took 7.5 s of the
    extend's 35.5 s and cleared 4 of the 25 pairs the lattice moves left, which
    the next deadline's lattice moves clear as well (the extend 27.6 s, its
    schedule 20 pairs short at x2 where it was 21, 29.9 s long where it was
    36.6 s). Without
    park-and-pass moves: on moons-batch2-1006 they left more pairs at the last
    deadline (retract 21 and extend 16, against 23 and 13), 6 + 11 positioners
    resting against 3 + 3, and a tail that failed (990 of 1,006 reached, where
    the plan without them is complete). What its window tries leave rests
    and a tail takes it home. With the per-positioner
    retiming on (``st.warp``; ``staged`` plans from random starts end far above
    its threshold), the refined knots are retimed without the smoothing (only
    the slow-down, see :func:`_retimed`): the retiming takes only the paths.
    Dropping the slow-down as well, with the phases' earlier window tries, was
    3-25% less planning on the batch fields (moons-batch2-1006, -0773, -0481,
    -0250, moons-batch1-0234), the plans 2% shorter to 3% longer (1006: 111 ->
    98 s; 0773: 193 -> 146 s); with the narrow tries it cost 0234 2.094x ->
    2.303x, so the slow-down stays."""
    settings = replace(st.schedule, stretch=stretch or EXTEND_STRETCH, park_poses=0,
                       pair_moves=False)
    return _schedule_grid(scenario, graph, start, goal, st, settings,
                          lower_bound_s(scenario.positioners, start, goal), rest=rest,
                          tries=tries or EXTEND_WINDOW_TRIES, part=part,
                          smoothing=not st.warp.active)


def joined(pos: Positioners, first: tuple[np.ndarray, np.ndarray],
           second: tuple[np.ndarray, np.ndarray], margin: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Knot times (K,) s and knots (K, N, 2) deg of grid ``first`` (times from 0,
    knots) followed by grid ``second``, which starts where ``first`` ends. Each
    keeps the limits at its own knots, but the knot they share is neither's: the
    intervals next to it get longer where the acceleration there breaks a limit
    (times x ``margin``; the path is the same)."""
    (t_a, q_a), (t_b, q_b) = first, second
    times = np.concatenate([t_a, t_a[-1] + t_b[1:] - t_b[0]])
    q = np.concatenate([q_a, q_b[1:]])
    return knot_times(pos, q, margin, h0=np.diff(times)), q


#: Deadlines (x the lower bound) of the schedule's second try: the first try's,
#: then longer ones for the positioners still in conflict.
RETRY_STRETCH = (1.0, 1.1, 1.2, 1.35, 1.5, 2.0, 3.0)
#: Deadlines (x its own lower bound, the longest fold) of ``staged``'s retract.
#: From random starts the folds wait on each other in chains, so the short
#: deadlines only cost time: on moons-batch2-1006 RETRY_STRETCH took 40 s and
#: left 23 pairs at x3 for a retract of 26.3 s, these 15 s and 28 pairs for
#: 17.5 s (the plan: 165 -> 129 s, 4.92x -> 4.74x). The extend's start at x1
#: (EXTEND_STRETCH): there (2.0, 3.0) gave 42.5 s of motion where RETRY_STRETCH
#: gave 28.1 s.
RETRACT_STRETCH = (2.0, 3.0)
#: Knots each side of a collision that its refinement window spans.
WINDOW_PAD = 40
#: Window refinement tries: the joint steps allowed between the refined knots, in
#: grid steps at full speed, what the try starts from (the schedule, or the
#: last or the first try's knots: only their windows still in collision are
#: refined again), and
#: its patience: "hasty" (groups give up where they stall, but in the last
#: round; see :func:`planner.refine.refine_windows`), "hasty throughout" (in the
#: last round too, which then widens no group still deep in collision),
#: "narrow" (hasty, one round, no group widened) or "patient". At
#: 1x the retiming has little to stretch (sdss5-500-s1: 1.32x the bound, where 2x
#: gave 1.92x); 2x has more room to get clear. From the last try, only the groups
#: it left in collision move faster than the grid (sdss5 10,000, one pair left at
#: 1x: clear in 21 s, 1.57x after slow_down, where 2x from the schedule gave
#: 1.93x). Only the first try is hasty (groups give up where they stall): on the
#: tiled sdss5 10,000 schedule a hasty 2x try from the last one left a pair
#: crossed after 26 s, where a patient one got clear in 14 s.
WINDOW_TRIES = ((1.0, "schedule", "hasty"), (2.0, "last try", "patient"),
                (2.0, "schedule", "patient"))
#: The window tries of ``scheduled`` on fields of TAIL_FIELD_MIN positioners or
#: more, where what they leave in collision rests and gets a tail (they were
#: ``staged``'s phases' too, before RETRACT_ and EXTEND_WINDOW_TRIES:
#: moons-batch2-1006 5.38x in 370 s with WINDOW_TRIES, 4.92x in 184 s with
#: these, 13 positioners rested by the retract instead of 3): not the third,
#: which refines every window of the field again from the schedule (nextgen
#: 26,000: the three tries left 1.1, 0.9 and 1.0 mm of overlap after 4,187, 791
#: and 3,464 QPs, and 21 positioners rested); and the first hasty throughout. Its
#: last round's widened groups of 24 over 300-370 knots took 14 s on sdss5 5,000
#: and 31 s on 10,000 and left the same pair crossed, which the 2x try then
#: cleared in 1-4 s (hasty throughout, the 2x try clears what is left in 2-6 s:
#: 10,000 170 -> 153 s of planning at 1.366x -> 1.388x; 5,000 92 -> 71 s of
#: ``planner plan``, the same plan at 1.400x).
TAIL_WINDOW_TRIES = (WINDOW_TRIES[0][:2] + ("hasty throughout",), WINDOW_TRIES[1])
#: ``staged``'s phases (see :func:`_phase`). From random starts the deep pairs
#: mostly do not get clear at 1x: the widened groups and later rounds of a 1x
#: try spent most of a phase's refinement and then failed. So the first try is
#: narrow (one round, no group widened; the extend's at 2x, see below). The retract's second is a
#: narrow 2x one (what it leaves, its tail folds, with everyone else folded: on
#: moons-batch2-1006 the patient 2x try took 26 s and left 10 of 27 in
#: collision anyway). The extend's is the patient 2x try from the narrow one;
#: where that fails, the 1x try with widened groups, back from the narrow
#: try's knots (from the 2x try's, it fails too), then 2x again
#: (moons-batch2-0481: 1.85x in 59 s, where the narrow and the 2x tries alone
#: left five to a tail, 2.44x in 90 s). The extend's deadlines stop at x2: at
#: x1.5 its search moved 18 pairs to 18, at x3 17 to 14, 4-7 s each, and the
#: windows clear what is left. moons-batch2-1006 with all three: 92 s of
#: planning -> 64 s, 2.325x -> 2.270x.
#: (Dec 18: stopping at x1.2 gave moons-batch2-1006 1.909x against 2.070x,
#: 0773 1.596x and 0234 1.756x, but random-start MOONS 700 seed 2 3.460x
#: against 1.829x: its window tries failed without the longer deadlines.)
#: The extend's narrow first try is at 2x, not 1x: the retiming (``st.warp``)
#: times its paths again anyway, and at 2x more windows get clear at once
#: (moons-batch2-1006: the 1x try took 8 s and left 14 positioners in
#: collision for the 2x try to clear in 0.3 s). Over the same warp and catch-up,
#: the extend took 5-43% less time on every batch and random-start MOONS field
#: tried but one, for plans 0-10% shorter (moons-batch2-0773 1.371x -> 1.287x,
#: -0250 1.419x -> 1.294x, random-start MOONS 700 seed 2 1.362x -> 1.315x,
#: seed 1 1.384x -> 1.369x, 300 seed 1 1.340x -> 1.299x), 1006 1.467x ->
#: 1.477x and random-start MOONS 300 seed 2 1.289x -> 1.294x a little longer;
#: moons-batch2-0481's extend took 14 -> 21 s for the same 1.307x.
#: Then without the x1.1 deadline (the search goes from x1 to x1.2 at once):
#: every batch field sooner and shorter (moons-batch2-1006 61.3 -> 56.5 s of
#: planning, 1.480x -> 1.477x; 0773 46.4 -> 41.9 s, 1.342x -> 1.332x; 0481
#: 34.9 -> 31.6 s, 1.334x -> 1.321x; 0234 29.5 -> 23.3 s; 0250 1.307x ->
#: 1.297x), the random-start MOONS fields of 300-700 the same within 1% but
#: 500 seed 1 1.300x -> 1.342x and 700 seed 2 1.356x -> 1.461x (70 -> 112 s,
#: most of it its catch-up); without x1.0 instead, 1006 took 92 s for 1.509x.
EXTEND_STRETCH = (1.0, 1.2, 1.35, 2.0)
EXTEND_WINDOW_TRIES = ((2.0, "schedule", "narrow"), WINDOW_TRIES[1],
                       (1.0, "first try", "hasty throughout"), WINDOW_TRIES[1])
RETRACT_WINDOW_TRIES = ((1.0, "schedule", "narrow"), (2.0, "last try", "narrow"))
#: The quick window try of fields below TAIL_FIELD_MIN (``scheduled`` and its
#: variants, not ``staged``'s phases) where the schedule left at most
#: QUICK_PAIRS pairs in conflict, before WINDOW_TRIES: the joint steps allowed,
#: in grid steps at full speed, from the schedule, hasty; kept when it retimes
#: (slowed down towards the grid's speed) within QUICK_SLACK of the schedule's
#: own makespan, else the tries follow and the shorter plan is kept
#: (sdss5-0500, one pair: 3 QPs, 1.122x, where the 1x try needs a widened group
#: of 20 and gives 1.144x; SDSS-V 500 seed 3, two pairs: 0.3 s and 2.8% over
#: the schedule, where the tries then took 22 s for 8.7% and the quick try was
#: kept anyway: 1.191x in 8 s at 1.03, in 31 s at 1.02). Not on more pairs: on sdss5 2,500 it took
#: 20 s on six groups and retimed 30% over, where the 1x try got clear in 10 s.
QUICK_TRY = 2.0
QUICK_PAIRS = 2
QUICK_SLACK = 1.03
#: Where the quick try retimes over QUICK_SLACK but within QUICK_FAIR of the
#: schedule's makespan, the first of the tries is narrow (one round, no group
#: widened): the most it can win is that excess, and its widened groups cost
#: more than a restart (SDSS-V 500 seed 9, 13% over: the 1x try's groups of 24
#: took 23 s and failed, then the restart planned 1.126x; narrow, it fails in
#: 1 s and the same restart follows: 40.7 -> 18.2 s). Over it, the tries as
#: they are (seed 5, 34% over: the 1x try's widened group of 24 gets clear in
#: 10 s, 1.101x; narrow, then the restart, whose quick try is as far over:
#: 1.466x).
QUICK_FAIR = 1.15
#: OSQP tolerance of the window refinement (1e-4 took 3-5x longer for the same
#: clearance; the clearances are measured again after every QP).
WINDOW_EPS = 1e-3

_STRATEGY = {"direct": _direct, "scheduled": _scheduled, "scheduled-reseeded": _scheduled_reseeded,
             "scheduled-slack": _scheduled_slack,
             "staged": _staged, "refined": _refined, "refined-blend": _refined_blend,
             "refined-straight": _refined_straight}
