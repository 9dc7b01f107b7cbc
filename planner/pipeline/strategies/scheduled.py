"""``scheduled`` and its variants: a space-time schedule of Ruckig-timed motions (on
large fields from the schedules of its tiles) whose remaining conflicts are refined in
time windows, then retimed where the refined knots break a limit (one common time per
knot keeps the coordination).

``scheduled-reseeded`` restarts the search with the next seed (its outcome depends on
its path); ``scheduled-slack`` goes on from where ``scheduled`` stopped with longer
deadlines, which only the positioners still in conflict use."""
from __future__ import annotations

from dataclasses import replace

from ...io.export import CommandTable, table_from_grid
from ...search.settings import ScheduleSettings
from ..settings import WindowTry
from ..strategy import PlanProblem, Strategy
from .tail import tail
from .windows import Grid, GridRequest, Restart, schedule_grid


def scheduled_once(problem: PlanProblem, settings: ScheduleSettings, tail_rest: bool,
                   tries: tuple[WindowTry, ...], quick: bool = False,
                   restart: Restart | None = None) -> tuple[CommandTable | None, str]:
    """A schedule from the start, refined and retimed, going on from the last search
    in the memo where these deadlines extend its own and it stopped at its last one.
    With ``tail_rest``, positioners the refinement leaves in collision rest on their
    starts and get a tail, instead of failing the strategy."""
    scenario, st = problem.scenario, problem.settings
    first = st.schedule.stretch
    previous = problem.memo.schedule
    resume = (previous if previous is not None and previous.stretch == first[-1]
              and settings.stretch[:len(first)] == first else None)
    out = schedule_grid(scenario, problem.graph, st, GridRequest(
        scenario.start, problem.goal, settings, problem.bound_s, tries, resume=resume,
        rest=scenario.start if tail_rest else None, quick=quick, restart=restart))
    # (a search that went on around stuck rows has other goals: not one to resume)
    problem.memo.schedule = out.search if not len(out.stuck) else None
    if out.grid is None:
        return None, out.detail
    grid, detail = out.grid, out.detail
    if len(out.resting) or len(out.stuck):
        times, q, more = tail(scenario, problem.graph, st, grid, problem.goal)
        grid, detail = (times, q), f"{detail}; {more}"
    return table_from_grid(scenario.positioners.ids, *grid), detail


def reseeded_grid(problem: PlanProblem) -> tuple[Grid | None, str]:
    """The search from scratch with the next seed, with only the first window try (a
    restart pays where its schedule is nearly clear); its grid (or None) and detail,
    also kept in the memo."""
    st = problem.settings
    settings = replace(st.schedule, seed=st.schedule.seed + 1)
    request = GridRequest(problem.scenario.start, problem.goal, settings, problem.bound_s,
                          st.windows.tries[:1], quick=True)
    out = schedule_grid(problem.scenario, problem.graph, replace(st, schedule=settings), request)
    detail = f"seed {settings.seed}: {out.detail}"
    problem.memo.restart_detail = detail
    return out.grid, detail


class Scheduled(Strategy):
    """The schedule on its own grid. On fields of ``tail_field_min`` positioners or
    more, those the refinement leaves in collision rest on their starts and a tail
    brings them home (with the tail window tries, and without tightening); on fields
    larger than ``whole_field_max`` up to ``reseed_max``, where the first window try
    leaves collisions, the search is restarted with the next seed before the other
    tries (small fields have the whole-field strategies instead)."""

    name = "scheduled"

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        st, n = problem.settings, problem.scenario.n
        rest = n >= st.portfolio.tail_field_min
        settings = replace(st.schedule, tighten_rows=0) if rest else st.schedule
        restart = ((lambda: reseeded_grid(problem))
                   if st.whole_field_max < n <= st.portfolio.reseed_max else None)
        tries = st.windows.tail_tries if rest else st.windows.tries
        return scheduled_once(problem, settings, rest, tries, quick=not rest, restart=restart)


class ScheduledReseeded(Strategy):
    """``scheduled`` from scratch with the next seed of its random choices (a restart
    of the local search), only the first window try. Not run again where it ran as
    ``scheduled``'s restart."""

    name = "scheduled-reseeded"

    def applies(self, problem: PlanProblem) -> bool:
        return problem.scenario.n <= problem.settings.portfolio.reseed_max

    def not_applicable(self, problem: PlanProblem) -> str:
        return (f"skipped: {problem.scenario.n} positioners > reseed_max "
                f"{problem.settings.portfolio.reseed_max}")

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        if problem.memo.restart_detail is not None:
            return None, f"ran as the restart of scheduled ({problem.memo.restart_detail})"
        grid, detail = reseeded_grid(problem)
        ids = problem.scenario.positioners.ids
        return (None if grid is None else table_from_grid(ids, *grid)), detail


class ScheduledSlack(Strategy):
    """The schedule with the longer deadlines of ``retry_stretch``, going on from where
    ``scheduled`` stopped when it ran; on fields of more than ``whole_field_max``
    positioners, with the rest and tail of ``scheduled``'s largest fields."""

    name = "scheduled-slack"

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        st, n = problem.settings, problem.scenario.n
        return scheduled_once(problem, replace(st.schedule, stretch=st.portfolio.retry_stretch),
                              n > st.whole_field_max, st.windows.tries,
                              quick=n < st.portfolio.tail_field_min)
