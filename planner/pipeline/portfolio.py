"""The strategy portfolio: which strategies run, in which order, and which plan wins.

Strategies run in the order of ``PlanSettings.strategies``; each candidate is verified
independently, and the first that verifies and reaches every goal wins, unless it is
over ``short_enough`` times the lower bound, in which case (see :func:`worth_more`)
further strategies may try. A field too large for the whole-field strategies whose
positioners mostly start unfolded and whose straight moves cross often tries
``staged`` right after ``direct`` (from such a start the schedule leaves more conflicts
than the window refinement removes, while both of ``staged``'s phases start folded).
Where no candidate reaches every goal, the verified one that reaches most is kept.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..verification import verify
from .goals import short_of_goal
from .polish import Candidate
from .result import Attempt
from .strategies import strategy_named
from .strategies.direct import straight_crossings
from .strategy import Budget, Outcome, OutcomeStatus, PlanProblem, Strategy


def large_and_unfolded(problem: PlanProblem) -> bool:
    """Whether the field has more than ``whole_field_max`` positioners, more than
    ``unfolded_share`` of them unfolded at the start."""
    scenario, st = problem.scenario, problem.settings
    fold = scenario.positioners.fold_beta
    away = np.abs(scenario.start[:, 1] - fold) > st.portfolio.unfolded_deg
    unfolded = float(np.mean(away)) if scenario.n else 0.0
    return scenario.n > st.whole_field_max and unfolded > st.portfolio.unfolded_share


def strategy_order(problem: PlanProblem, crossings: float = np.inf) -> tuple[str, ...]:
    """The strategies of the settings in the order tried: ``staged`` right after
    ``direct`` on a large field that starts unfolded where the straight moves cross in
    more than ``staged_crossings`` pairs per positioner (``crossings``)."""
    st = problem.settings
    order = st.strategies
    if "staged" not in order or not large_and_unfolded(problem) \
            or crossings <= st.portfolio.staged_crossings:
        return order
    rest = [name for name in order if name != "staged"]
    at = 1 if rest[:1] == ["direct"] else 0
    return tuple(rest[:at] + ["staged"] + rest[at:])


def worth_more(problem: PlanProblem, best: Candidate, name: str) -> bool:
    """Whether strategy ``name`` is tried after the verified plan ``best``: where that
    plan is over ``short_enough`` times the bound, on fields of at most
    ``whole_field_max`` positioners any strategy; on larger ones below
    ``tail_field_min``, after a ``scheduled`` plan, the search's restart and its
    going on with longer deadlines."""
    st, n = problem.settings, problem.scenario.n
    if best.table.makespan_s <= st.portfolio.short_enough * problem.bound_s:
        return False
    if name == "scheduled-reseeded" and n > st.portfolio.reseed_max:
        return False
    if n <= st.whole_field_max:
        return True
    return (n < st.portfolio.tail_field_min
            and best.strategy in ("scheduled", "scheduled-reseeded")
            and name in ("scheduled-reseeded", "scheduled-slack"))


@dataclass
class PortfolioRun:
    """What the portfolio found: the best complete candidate, else the verified one
    that leaves fewest positioners short (with those rows), the attempts, and each
    strategy's and verification's wall time (s)."""

    best: Candidate | None = None
    partial: tuple[Candidate, np.ndarray] | None = None
    attempts: list[Attempt] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


def run_portfolio(problem: PlanProblem, on_stage: Callable[[str], None],
                  strategies: Sequence[Strategy] | None = None,
                  attempts: list[Attempt] | None = None) -> PortfolioRun:
    """Run the strategies (default: those the settings name, in :func:`strategy_order`)
    on ``problem``, verify each candidate and choose from their outcomes; the
    attempts are appended to ``attempts`` where given (the run's list is that one)."""
    st = problem.settings
    run = PortfolioRun(attempts=[] if attempts is None else attempts)
    staged_first = False
    if strategies is None:
        crossings = straight_crossings(problem) if large_and_unfolded(problem) else 0.0
        staged_first = crossings > st.portfolio.staged_crossings
        strategies = [strategy_named(name) for name in strategy_order(problem, crossings)]
    budget = Budget.of(st.time_limit_s)
    for strategy in strategies:
        if run.best is not None and not worth_more(problem, run.best, strategy.name):
            continue
        if run.best is None and run.partial is not None and staged_first:
            break   # from such a start the schedule leaves more than staged did
        if not strategy.applies(problem):
            if strategy.whole_field:
                run.attempts.append(Attempt(strategy.name, False, float("nan"),
                                            strategy.not_applicable(problem), 0.0))
            continue
        on_stage(strategy.name)
        outcome = strategy.run(problem, budget)
        if outcome.status is not OutcomeStatus.OUT_OF_TIME:
            run.timings_s[strategy.name] = outcome.wall_time_s
        if outcome.table is None:
            run.attempts.append(Attempt(strategy.name, False, float("nan"), outcome.detail,
                                        outcome.wall_time_s))
            continue
        judge(problem, run, outcome, on_stage)
    return run


def judge(problem: PlanProblem, run: PortfolioRun, outcome: Outcome,
          on_stage: Callable[[str], None]) -> None:
    """Verify the outcome's candidate table (as the file will hold it) and keep it in
    ``run`` as the best, or as the best partial plan."""
    if outcome.table is None:
        raise ValueError("judge: the outcome has no table")
    scenario, name = problem.scenario, outcome.strategy
    table = outcome.table.as_written()
    tv = time.perf_counter()
    on_stage(f"verify {name}")
    result = verify(scenario, table, problem.settings.verify)
    run.timings_s[f"verify_{name}"] = time.perf_counter() - tv
    short = short_of_goal(scenario, table, problem.goal)
    ok = result.ok and not len(short)
    note = ("" if ok else f"; verified, but {len(short)} positioners end short of their goals"
            if result.ok else f"; verification failed: {len(result.violations)} violations")
    run.attempts.append(Attempt(name, ok, table.makespan_s, outcome.detail + note,
                                outcome.wall_time_s + time.perf_counter() - tv))
    candidate = Candidate(table, result, name)
    if ok and (run.best is None or table.makespan_s < run.best.table.makespan_s):
        run.best = candidate
    elif result.ok and not ok and (run.partial is None or len(short) < len(run.partial[1])):
        run.partial = (candidate, short)
