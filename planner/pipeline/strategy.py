"""The strategy interface: a planning problem in, a typed outcome out.

A strategy is an object with a ``name``, ``applies(problem)`` (whether it is worth
trying on this problem at all) and ``run(problem, budget) -> Outcome``. The portfolio
(:mod:`planner.pipeline.portfolio`) runs strategies in order, verifies each candidate
table, and chooses from their outcomes.
"""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ..io.export import CommandTable
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Scenario
from ..search.settings import ScheduleResult
from .settings import PlanSettings


@dataclass
class Memo:
    """Work that one strategy does and a later one reuses, for one problem: the CAPF
    warm start (K, N, 2) deg, the last schedule searched (``scheduled-slack`` goes on
    from it), and the detail of ``scheduled``'s restart where it ran (then
    ``scheduled-reseeded`` has nothing left to do)."""

    rollout: np.ndarray | None = None
    schedule: ScheduleResult | None = None
    restart_detail: str | None = None


@dataclass(frozen=True)
class PlanProblem:
    """One field to plan: the scenario, its neighbour graph, the goal poses (N, 2) deg
    (the checked targets, problems resolved), the lower bound (s) on the makespan,
    the settings, and the memo the strategies share."""

    scenario: Scenario
    graph: NeighbourGraph
    goal: np.ndarray
    bound_s: float
    settings: PlanSettings
    memo: Memo = field(default_factory=Memo, compare=False)


@dataclass(frozen=True)
class Budget:
    """The wall-clock time (``time.perf_counter`` s) by which a strategy should stop
    starting new work (inf: none)."""

    deadline_s: float = float("inf")

    @classmethod
    def of(cls, limit_s: float | None) -> Budget:
        return cls() if limit_s is None else cls(time.perf_counter() + limit_s)

    @property
    def spent(self) -> bool:
        return time.perf_counter() >= self.deadline_s


class OutcomeStatus(Enum):
    """PLANNED: a candidate table (still to be verified); FAILED: the strategy ran and
    found none; NOT_APPLICABLE: it does not apply to this problem; OUT_OF_TIME: the
    budget was spent before it started."""

    PLANNED = "planned"
    FAILED = "failed"
    NOT_APPLICABLE = "not_applicable"
    OUT_OF_TIME = "out_of_time"


@dataclass(frozen=True)
class Outcome:
    """What a strategy's run gave: its status, the candidate table (None unless
    PLANNED), what it did in words, and its wall time (s)."""

    strategy: str
    status: OutcomeStatus
    table: CommandTable | None
    detail: str
    wall_time_s: float = 0.0

    @classmethod
    def of(cls, strategy: str, table: CommandTable | None, detail: str,
           started_s: float) -> Outcome:
        """PLANNED with ``table``, FAILED without; timed from ``started_s``."""
        status = OutcomeStatus.FAILED if table is None else OutcomeStatus.PLANNED
        return cls(strategy, status, table, detail, time.perf_counter() - started_s)


class Strategy(ABC):
    """A way of planning a whole field. Subclasses set ``name`` and implement
    :meth:`plan_table`; ``whole_field`` marks the whole-field SCP strategies, which
    apply only up to ``PlanSettings.whole_field_max`` positioners."""

    name: str = ""
    whole_field: bool = False

    def applies(self, problem: PlanProblem) -> bool:
        """Whether this strategy is worth trying on ``problem``."""
        return not self.whole_field or problem.scenario.n <= problem.settings.whole_field_max

    def run(self, problem: PlanProblem, budget: Budget | None = None) -> Outcome:
        """The strategy's candidate table for ``problem`` (unverified), as an Outcome."""
        if budget is not None and budget.spent:
            return Outcome(self.name, OutcomeStatus.OUT_OF_TIME, None, "time limit reached")
        if not self.applies(problem):
            return Outcome(self.name, OutcomeStatus.NOT_APPLICABLE, None,
                           self.not_applicable(problem))
        started = time.perf_counter()
        table, detail = self.plan_table(problem)
        return Outcome.of(self.name, table, detail, started)

    def not_applicable(self, problem: PlanProblem) -> str:
        """Why the strategy does not apply, in words."""
        return (f"skipped: {problem.scenario.n} positioners > whole_field_max "
                f"{problem.settings.whole_field_max}")

    @abstractmethod
    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        """The candidate table (None where the strategy finds none) and its detail."""
