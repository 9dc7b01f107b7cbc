"""``plan(scenario)``: the main job, from a scenario to a verified command table.

Stages, each timed in the result:

1. **check** and **precheck**: the end poses (targets; the start pose where a positioner has no
   target, an unreachable one, or loses an end-pose collision to a higher-priority
   target; :func:`planner.pipeline.goals.resolve_goals`), then the completeness
   equation over the whole field (:class:`Precheck`: which neighbourhoods the potential
   field's equilibrium leaves short, reported in ``report.json``);
2. **lower bound**: Ruckig's time-optimal single moves, and where fiducials or
   disabled arms force a move off its straight line, the least time around them
   (:func:`planner.feasibility.static_reach.static_move_times`): the larger sets
   the deadlines;
3. **strategies** (:mod:`planner.pipeline.portfolio`): each candidate table is
   verified independently; ``direct`` (straight moves), ``scheduled`` and its
   variants (a space-time schedule refined in time windows), ``staged`` (retract,
   then extend) and, on small fields, whole-field SCP from three warm starts;
4. **polish** (:mod:`planner.pipeline.polish`): the winner retimed per positioner
   (``warp``, with shortened paths where far from the bound), then its latecomers
   caught up, then the group that still ends it last solved for minimum time by
   IPOPT through CasADi (:mod:`planner.optimise.mintime`), each verified again and
   kept only where it ends sooner;
5. **simplify** (off by default): the knot budget, verified again;
6. **late starts** (``--skew-s S``): start offsets that keep every pair clear at every
   lag up to S (:mod:`planner.pipeline.late_starts`), or no plan.

Disabled positioners hold their start poses: the others are planned around them
(:mod:`planner.pipeline.disabled`) and the whole table is verified again.

Status: COMPLETE (verified, every feasible target reached), INCOMPLETE (verified, some
targets unreached, each with a reason), NO_PLAN (no candidate verified).
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..feasibility.check import CheckResult, check
from ..feasibility.completeness import predict
from ..feasibility.static_reach import static_move_times
from ..model.motion import lower_bound_s
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Scenario
from ..retime.simplify import SimplifyResult, simplify
from .disabled import plan_around_disabled
from .goals import left_short, resolve_goals
from .late_starts import robust_to_late_starts
from .polish import (
    Candidate,
    catching_up,
    caught_up,
    min_timed,
    timing_min,
    warp_grid,
    warped,
)
from .portfolio import PortfolioRun, run_portfolio
from .result import (
    Attempt,
    PlanResult,
    PlanStatus,
    Precheck,
    Stage,
    Unreached,
    attempt_stage,
    stages_of,
)
from .settings import PlanSettings
from .strategy import PlanProblem, Strategy

log = logging.getLogger(__name__)


def plan(scenario: Scenario, settings: PlanSettings | None = None,
         on_stage: Callable[[str], None] | None = None,
         strategies: Sequence[Strategy] | None = None) -> PlanResult:
    """Plan ``scenario`` (see the module docstring) and return the verified result.

    ``settings``: every number the planner uses (default ``PlanSettings()``).
    ``on_stage(name)`` is called as each stage (check, a strategy, its verification,
    warp, catch-up, simplify) begins. ``strategies``: strategy objects to run in this
    order instead of those the settings name (for a strategy of your own)."""
    st = settings or PlanSettings()
    if scenario.positioners.disabled.any():
        return plan_around_disabled(scenario, st,
                                    lambda movable: plan(movable, st, on_stage, strategies))
    stage = StageLog(on_stage)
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
    pre = _precheck(scenario, checked, graph, stage) if st.precheck else None
    t1 = time.perf_counter()
    bound = lower_bound_s(pos, scenario.start, goal)
    around = static_move_times(scenario, goal, bound)
    static = max(bound, float(around.max(initial=0.0)))
    timings["lower_bound"] = time.perf_counter() - t1
    stage.done(stages_of((), timings, pre))
    problem = PlanProblem(scenario, graph, goal, static, st)
    if start_problems:
        stage.attempts.append(Attempt(
            "none", False, float("nan"),
            f"start poses collide ({len(start_problems)} problems)", 0.0))
        run = PortfolioRun(attempts=stage.attempts)
    else:
        run = run_portfolio(problem, stage, strategies, stage.attempts)
    timings.update(run.timings_s)
    best = run.best
    if best is None and run.partial is not None:   # the verified plan that reaches most
        best = run.partial[0]
        unreached = left_short(scenario, best.strategy, run.partial[1], unreached)
    best, simplified = _polished(problem, best, run.attempts, timings, stage)
    if best is not None and st.late_starts.skew_s > 0:
        best = _robust(problem, best, run.attempts, timings, stage)
    timings["total"] = time.perf_counter() - t0
    result = _result(scenario, st, best, unreached, bound, run.attempts, timings, simplified)
    stage.flush()
    return replace(result, precheck=pre,
                   static_bound_s=_reached_bound(best, scenario, goal, bound, around))


class StageLog:
    """The stage callback ``plan`` passes on: calls ``on_stage(name)`` as each stage
    begins, and logs (INFO: ``plan -v``) each stage once it has ended, with its wall
    time and the best makespan before and after it: the attempts appended to
    :attr:`attempts` (strategies, polishing) when the next stage begins or at
    :meth:`flush`."""

    def __init__(self, on_stage: Callable[[str], None] | None) -> None:
        self.on_stage = on_stage
        self.attempts: list[Attempt] = []
        self.logged = 0
        self.best: float | None = None

    def __call__(self, name: str) -> None:
        self.flush()
        if self.on_stage is not None:
            self.on_stage(name)

    def done(self, stages: Sequence[Stage]) -> None:
        for s in stages:
            log.info("stage %-22s %8.3f s  makespan %s -> %s  %s", s.name, s.wall_s,
                     _s(s.makespan_before_s), _s(s.makespan_after_s), s.detail[:120])

    def flush(self) -> None:
        """Log the attempts not yet logged."""
        for a in self.attempts[self.logged:]:
            s = attempt_stage(a, self.best)
            self.best = s.makespan_after_s
            self.done([s])
        self.logged = len(self.attempts)


def _robust(problem: PlanProblem, best: Candidate, attempts: list[Attempt],
            timings: dict[str, float], stage: Callable[[str], None]) -> Candidate | None:
    """``best`` made robust to late starts (:mod:`planner.pipeline.late_starts`), or
    None where it cannot be: a table that is not robust is not what was asked for."""
    stage("late-starts")
    ts = time.perf_counter()
    st = problem.settings
    robust = robust_to_late_starts(problem.scenario, best.table, st.late_starts, st.verify)
    timings["late_starts"] = time.perf_counter() - ts
    if robust.table is None or robust.verification is None:
        attempts.append(Attempt("late-starts", False, float("nan"), robust.detail,
                                timings["late_starts"]))
        return None
    attempts.append(Attempt("late-starts", True, robust.table.makespan_s, robust.detail,
                            timings["late_starts"]))
    return Candidate(robust.table, robust.verification, best.strategy)


def _reached_bound(best: Candidate | None, scenario: Scenario, goal: np.ndarray,
                   bound: float, around: np.ndarray) -> float | None:
    """The bound (s) of the moves the table makes: the straight ``bound``, or the
    largest of ``around`` (N,) s over the rows it brings to their goals (N, 2) deg
    where that is larger (None: no table)."""
    if best is None:
        return None
    ends = best.table.end_pose(scenario.positioners.ids)
    at_goal = np.abs(ends - goal).max(axis=1) <= 1e-6
    return max(bound, float(around[at_goal].max(initial=0.0)))


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _precheck(scenario: Scenario, checked: CheckResult, graph: NeighbourGraph,
              stage: Callable[[str], None]) -> Precheck:
    """Stage one: the completeness equation over the whole field, around the checked
    end poses (:func:`predict`)."""
    stage("precheck")
    t = time.perf_counter()
    prediction = predict(scenario, checked=checked, graph=graph)
    bad = prediction.incomplete
    flagged = sorted({int(m) for h in bad for m in h.members})
    return Precheck(prediction.complete, tuple(flagged), len(bad),
                    len(prediction.neighbourhoods), time.perf_counter() - t)


def _polished(problem: PlanProblem, best: Candidate | None, attempts: list[Attempt],
              timings: dict[str, float], stage: Callable[[str], None]
              ) -> tuple[Candidate | None, SimplifyResult | None]:
    """``best`` retimed, caught up and simplified as the settings ask, each step's
    attempt and wall time recorded."""
    st, ids = problem.settings, problem.scenario.positioners.ids
    grid = None if best is None else warp_grid(st, best.table, problem.bound_s, ids)

    def warp_step(p: PlanProblem, b: Candidate) -> tuple[Candidate, Attempt]:
        assert grid is not None
        return warped(p, b, grid)
    steps: list[tuple[str, str, Callable[[Candidate], bool],
                      Callable[[PlanProblem, Candidate], tuple[Candidate, Attempt]]]] = [
        ("warp", "warp", lambda b: grid is not None, warp_step),
        ("catch-up", "catch_up", lambda b: catching_up(st, b.table, problem.bound_s, ids),
         caught_up),
        ("min-time", "min_time", lambda b: timing_min(st, b.table, problem.bound_s, ids),
         min_timed)]
    for name, key, wanted, step in steps:
        if best is not None and wanted(best):
            ts = time.perf_counter()
            stage(name)
            best, attempt = step(problem, best)
            attempts.append(attempt)
            timings[key] = time.perf_counter() - ts
    simplified = None
    if best is not None and st.simplify.active:
        ts = time.perf_counter()
        stage("simplify")
        simplified = simplify(problem.scenario, best.table, st.simplify, st.verify)
        timings["simplify"] = time.perf_counter() - ts
        attempts.append(Attempt("simplify", simplified.ok, simplified.makespan_after_s,
                                f"{simplified.knots_before} -> {simplified.knots_after} "
                                f"knots: {simplified.detail}", timings["simplify"]))
        best = (Candidate(simplified.table, simplified.verification, best.strategy)
                if simplified.ok and simplified.verification is not None else None)
    return best, simplified


def _result(scenario: Scenario, st: PlanSettings, best: Candidate | None,
            unreached: list[Unreached], bound: float, attempts: list[Attempt],
            timings: dict[str, float], simplified: SimplifyResult | None) -> PlanResult:
    if best is None:
        return PlanResult(PlanStatus.NO_PLAN, None, None, None, tuple(unreached),
                          scenario.targets.m, bound, tuple(attempts), timings, st, simplified)
    status = PlanStatus.COMPLETE if not unreached else PlanStatus.INCOMPLETE
    return PlanResult(status, best.table, best.verification, best.strategy, tuple(unreached),
                      scenario.targets.m, bound, tuple(attempts), timings, st, simplified)
