"""The settings tree of ``plan``: every number the portfolio and its strategies use,
with its unit and meaning, in one frozen dataclass per concern.

``PlanSettings`` holds the stages' own settings (timing, schedule, verify, warp,
shorten, catch-up, simplify) and two of the pipeline's: ``PortfolioSettings``
(which strategies run, and when) and ``WindowSettings`` (how a schedule's
remaining conflicts are refined in time windows).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import TypedDict

from ..model.errors import SettingsError
from ..model.motion import TimingSettings
from ..optimise.catchup_qp import CatchUpSettings
from ..optimise.mintime import MinTimeSettings
from ..retime.shorten import ShortenSettings
from ..retime.simplify import SimplifySettings
from ..retime.warp import WarpSettings
from ..search.settings import ScheduleSettings
from ..verification import VerifySettings
from .late_starts import LateStartSettings

#: Every strategy, in the order tried; the first that verifies wins (``direct``,
#: when it verifies, is within the limit margin of the lower bound).
STRATEGIES = ("direct", "scheduled", "scheduled-reseeded", "refined-blend", "scheduled-slack",
              "staged", "refined", "refined-straight")


class Source(str, Enum):
    """Where a window try starts: the schedule's knots, or the knots of the last or
    of the first try (only their windows still in collision are refined again)."""

    SCHEDULE = "schedule"
    LAST_TRY = "last try"
    FIRST_TRY = "first try"


class Patience(str, Enum):
    """How long a window try's groups keep going (see ``refine_windows``): HASTY,
    groups give up where they stall, except in the last round; HASTY_THROUGHOUT, in
    the last round too (which then widens no group still deep in collision);
    NARROW, hasty, one round, no group widened; PATIENT, no group gives up."""

    HASTY = "hasty"
    HASTY_THROUGHOUT = "hasty throughout"
    NARROW = "narrow"
    PATIENT = "patient"

    def refine_arguments(self) -> RefineArguments:
        """``refine_windows``' keyword arguments for this patience."""
        args = RefineArguments(hasty=self is not Patience.PATIENT,
                               patient_last=self is not Patience.HASTY_THROUGHOUT)
        if self is Patience.NARROW:
            args["rounds"], args["widen"] = 1, 0
        return args


class RefineArguments(TypedDict, total=False):
    """The keyword arguments of ``refine_windows`` that a window try's patience sets."""

    hasty: bool
    patient_last: bool
    rounds: int
    widen: int


@dataclass(frozen=True)
class WindowTry:
    """One window refinement try: factor, the joint steps allowed between refined
    knots in grid steps at full speed (1: the grid's own speed); source, the knots
    it starts from; patience, how long its groups keep going."""

    factor: float
    source: Source
    patience: Patience


def _tries(*spec: tuple[float, str, str]) -> tuple[WindowTry, ...]:
    return tuple(WindowTry(f, Source(s), Patience(p)) for f, s, p in spec)


@dataclass(frozen=True)
class WindowSettings:
    """How a schedule's remaining conflicts are refined in time windows.

    pad: knots each side of a collision that its window spans; eps: OSQP's
    tolerance there (the clearances are measured again after every QP); tries:
    the window tries of ``scheduled``; tail_tries: those of ``scheduled`` on fields
    of ``PortfolioSettings.tail_field_min`` positioners or more (what they leave in
    collision rests and gets a tail); extend_tries / retract_tries: those of
    ``staged``'s two phases (what they leave rests, and a tail takes it home).
    quick_factor: the grid steps of the quick try, made first where the schedule
    left at most quick_pairs pairs in conflict; it is kept where it retimes within
    quick_slack (ratio) of the schedule's makespan, and within quick_fair the first
    of the tries is narrow (the most the tries can win is that excess)."""

    pad: int = 40
    eps: float = 1e-3
    tries: tuple[WindowTry, ...] = _tries((1.0, "schedule", "hasty"),
                                          (2.0, "last try", "patient"),
                                          (2.0, "schedule", "patient"))
    tail_tries: tuple[WindowTry, ...] = _tries((1.0, "schedule", "hasty throughout"),
                                               (2.0, "last try", "patient"))
    extend_tries: tuple[WindowTry, ...] = _tries((2.0, "schedule", "narrow"),
                                                 (2.0, "last try", "patient"),
                                                 (1.0, "first try", "hasty throughout"),
                                                 (2.0, "last try", "patient"))
    retract_tries: tuple[WindowTry, ...] = _tries((1.0, "schedule", "narrow"),
                                                  (2.0, "last try", "narrow"))
    quick_factor: float = 2.0
    quick_pairs: int = 2
    quick_slack: float = 1.03
    quick_fair: float = 1.15

    def __post_init__(self) -> None:
        for name in ("tries", "tail_tries", "extend_tries", "retract_tries"):
            tries = getattr(self, name)
            if not tries or tries[0].source is not Source.SCHEDULE:
                raise SettingsError(f"windows.{name}", tries,
                                    "need at least one try, the first from the schedule")
        if self.pad < 1 or self.eps <= 0 or self.quick_factor <= 0 or self.quick_pairs < 0 \
                or not 1.0 <= self.quick_slack <= self.quick_fair:
            raise SettingsError("windows", self, "need pad >= 1, eps > 0, quick_factor > 0, "
                                "quick_pairs >= 0, 1 <= quick_slack <= quick_fair")


@dataclass(frozen=True)
class PortfolioSettings:
    """Which strategies run, in which order, and how long they go on.

    short_enough: makespan (x the lower bound) under which the first verified plan
    wins; above it, small fields try the remaining strategies too, and the
    shortest verified plan wins. reseed_max: positioners up to which
    ``scheduled-reseeded`` (a restart of the search with the next seed) runs.
    tail_field_min: positioners from which ``scheduled`` rests what its window
    refinement leaves in collision and adds a tail, instead of failing.
    unfolded_deg: a positioner counts as unfolded at the start when its beta is
    this far (deg) below its range maximum; unfolded_share: the share of unfolded
    positioners above which, together with staged_crossings (pairs per positioner
    whose straight moves cross), a field too large for the whole-field strategies
    tries ``staged`` right after ``direct``. overlap_chunk: knots per chunk when
    straight moves are tested for overlapping arms. retry_stretch: the deadlines
    (x the lower bound) of ``scheduled-slack``; retract_stretch and extend_stretch:
    those of ``staged``'s retract (x its own bound, the longest fold) and extend.
    tuck: ``staged``'s folded pose turns alpha against beta by this fraction of
    beta's fold, so that the tip heads for the centre. tail_hops: neighbour hops
    around the positioners a grid leaves short whose warm start a tail moves (a
    second try with one more). warm_step_deg / straight_step_deg: the largest
    joint motion (deg) between knots of the CAPF and straight-line warm starts;
    min_knots / max_knots: the knot counts of a refinement grid. rollout_t_max_s
    and rollout_give_up_s: the CAPF warm start's simulated time and its stall
    limit (s). sample_travel_buffers: the largest motion of a beta arm between
    schedule samples, in buffers (the schedule checks clearance at its samples)."""

    short_enough: float = 1.5
    reseed_max: int = 1000
    tail_field_min: int = 5000
    unfolded_deg: float = 10.0
    unfolded_share: float = 0.5
    staged_crossings: float = 0.3
    overlap_chunk: int = 8
    retry_stretch: tuple[float, ...] = (1.0, 1.1, 1.2, 1.35, 1.5, 2.0, 3.0)
    retract_stretch: tuple[float, ...] = (2.0, 3.0)
    extend_stretch: tuple[float, ...] = (1.0, 1.2, 1.35, 2.0)
    tuck: float = 0.5
    tail_hops: int = 2
    warm_step_deg: float = 8.0
    straight_step_deg: float = 2.0
    min_knots: int = 40
    max_knots: int = 400
    rollout_t_max_s: float = 60.0
    rollout_give_up_s: float = 15.0
    sample_travel_buffers: float = 1.0

    def __post_init__(self) -> None:
        ok = (self.short_enough >= 1.0 and self.reseed_max >= 0 and self.tail_field_min >= 0
              and 0.0 <= self.unfolded_share <= 1.0 and self.staged_crossings >= 0
              and self.overlap_chunk >= 1 and self.tail_hops >= 0 and self.tuck >= 0
              and self.warm_step_deg > 0 and self.straight_step_deg > 0
              and 2 <= self.min_knots <= self.max_knots and self.sample_travel_buffers > 0
              and all(len(s) and min(s) > 0 for s in (self.retry_stretch,
                                                      self.retract_stretch,
                                                      self.extend_stretch)))
        if not ok:
            raise SettingsError("portfolio", self, "a threshold is out of its range")


@dataclass(frozen=True)
class PlanSettings:
    """Everything ``plan`` uses. timing, schedule, verify: the stages' settings;
    strategies: those tried, in order (see :data:`STRATEGIES`); whole_field_max:
    the most positioners the whole-field SCP strategies are tried on; simplify:
    the knot budget applied to the verified table (off by default); warp: the
    per-positioner retiming of the best plan; shorten: its paths shortened before
    that retiming; catch_up: the positioners that end it last re-timed; min_time: the
    group that still ends it last solved for minimum time (CasADi, IPOPT);
    portfolio, windows: see :class:`PortfolioSettings` and :class:`WindowSettings`;
    time_limit_s: wall time (s) after which no further strategy is started
    (None: no limit; a strategy that has started runs to its end); stuck_cover_mm:
    how much wider (mm) than a disabled positioner's capsule the discs that stand for
    it while the others are planned may be (smaller: more discs); precheck: run the
    completeness equation over the field before planning (reported, see ``Precheck``);
    late_starts: robustness to late starts (``skew_s`` > 0: the plan must stay clear
    when any positioner starts up to that late)."""

    timing: TimingSettings = field(default_factory=TimingSettings)
    schedule: ScheduleSettings = field(default_factory=ScheduleSettings)
    verify: VerifySettings = field(default_factory=VerifySettings)
    simplify: SimplifySettings = field(default_factory=SimplifySettings)
    warp: WarpSettings = field(default_factory=WarpSettings)
    shorten: ShortenSettings = field(default_factory=ShortenSettings)
    catch_up: CatchUpSettings = field(default_factory=CatchUpSettings)
    min_time: MinTimeSettings = field(default_factory=MinTimeSettings)
    portfolio: PortfolioSettings = field(default_factory=PortfolioSettings)
    windows: WindowSettings = field(default_factory=WindowSettings)
    strategies: tuple[str, ...] = STRATEGIES
    whole_field_max: int = 150
    time_limit_s: float | None = None
    stuck_cover_mm: float = 0.005
    precheck: bool = True
    late_starts: LateStartSettings = field(default_factory=LateStartSettings)

    def __post_init__(self) -> None:
        unknown = [name for name in self.strategies if name not in STRATEGIES]
        if unknown or not self.strategies:
            raise SettingsError("strategies", self.strategies,
                                f"choose from {', '.join(STRATEGIES)}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise SettingsError("time_limit_s", self.time_limit_s, "must be > 0")
        if not self.stuck_cover_mm > 0:
            raise SettingsError("stuck_cover_mm", self.stuck_cover_mm, "must be > 0")
