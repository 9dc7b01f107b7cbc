"""``staged``: retract, then extend. A schedule from the folded pose to the start,
played backwards (everybody folds), then one from the folded pose to the goal. Both
start folded, where the schedule is at its best; the makespan is their sum, and a
little more where they meet. Positioners a phase leaves short get a refined tail."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...io.export import CommandTable, table_from_grid
from ...model.geometry import forward_kinematics, pair_clearance
from ...model.motion import lower_bound_s
from ...model.neighbours import NeighbourGraph
from ...model.scenario import Scenario
from ...search.schedule import rested
from ...search.settings import ScheduleResult
from ...workers import Workers
from ..goals import clear_ends, unreached_rows
from ..settings import PlanSettings, WindowTry
from ..strategy import PlanProblem, Strategy
from .tail import joined, tail
from .windows import Grid, GridOutcome, GridRequest, schedule_grid


def folded_pose(scenario: Scenario, tuck: float) -> np.ndarray:
    """(N, 2) deg: every positioner with beta at its model's fold (``fold_beta``, where
    the arm fits inside its own cell) and alpha at its park angle where the model
    names one, else turned from its start against beta's fold by ``tuck`` of it,
    within alpha's range (so that the tip heads for the centre instead of sweeping
    sideways into the neighbours; exactly so for equal arms)."""
    pos = scenario.positioners
    fold = scenario.start.copy()
    fold[:, 1] = pos.fold_beta
    tucked = np.clip(scenario.start[:, 0] - tuck * (fold[:, 1] - scenario.start[:, 1]),
                     pos.joint_range[:, 0, 0], pos.joint_range[:, 0, 1])
    fold[:, 0] = np.where(np.isnan(pos.fold_alpha), tucked, pos.fold_alpha)
    return fold


def phase(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, start: np.ndarray,
          goal: np.ndarray, rest: np.ndarray, part: ScheduleResult | None = None,
          retract: bool = False) -> GridOutcome:
    """One phase of ``staged``: the schedule grid from ``start`` to ``goal`` (N, 2) deg
    with the retract's or the extend's deadlines and window tries, going on from
    ``part`` if given, positioners it leaves in collision resting on ``rest`` (what
    rests, a tail takes home). Without pair, cluster and park-and-pass moves (the
    next deadline's lattice moves clear what they would). With the per-positioner
    retiming on, the refined knots are retimed without the smoothing: the retiming
    takes only the paths. (Runs in a worker process too.)"""
    pf = st.portfolio
    stretch = pf.retract_stretch if retract else pf.extend_stretch
    tries: tuple[WindowTry, ...] = (st.windows.retract_tries if retract
                                    else st.windows.extend_tries)
    settings = replace(st.schedule, stretch=stretch, park_poses=0, pair_moves=False)
    return schedule_grid(scenario, graph, st, GridRequest(
        start, goal, settings, lower_bound_s(scenario.positioners, start, goal), tries,
        part=part, rest=rest, smoothing=not st.warp.active))


def retract(scenario: Scenario, graph: NeighbourGraph, st: PlanSettings, fold: np.ndarray,
            tail_workers: int | None = None) -> tuple[Grid, str, np.ndarray]:
    """``staged``'s retract: the phase from ``fold`` (N, 2) deg to the start played
    backwards, then a tail that folds those it leaves on their starts (with
    ``tail_workers``, if given, instead of ``st.schedule.workers``). Its grid, detail
    and the rows still unfolded at its end (resting on their starts throughout).
    (Runs in a worker process beside the extend.)"""
    out = phase(scenario, graph, st, fold, scenario.start, scenario.start, retract=True)
    if out.grid is None:      # (a phase with somewhere to rest always has a grid)
        raise RuntimeError("retract phase without a grid")
    t_a, q_a = out.grid
    detail, unfolded = out.detail, out.resting
    times, q = t_a[-1] - t_a[::-1], q_a[::-1]
    if len(unfolded):
        tail_st = st if tail_workers is None else replace(
            st, schedule=replace(st.schedule, workers=tail_workers))
        times, q, more = tail(scenario, graph, tail_st, (times, q), fold,
                              "their folded poses")
        detail += f"; retract {more}"
    unfolded = unreached_rows(q[-1], fold)
    return (times, q), detail, unfolded


class Staged(Strategy):
    """Retract, then extend. The two phases run side by side: the retract in one worker
    process without workers of its own (the two phases fill two cores), the extend
    with ``schedule.workers``; the retract's tail refines its warm starts in a pool of
    its own once the extend is mostly done. Where the retract's tail leaves some
    unfolded, the extend's search goes on from where it stopped with them resting on
    their starts, those whose goals they cover ending folded, for the tail at the
    goals to take home."""

    name = "staged"

    def plan_table(self, problem: PlanProblem) -> tuple[CommandTable | None, str]:
        scenario, graph, st = problem.scenario, problem.graph, problem.settings
        pos, goal = scenario.positioners, problem.goal
        fold = folded_pose(scenario, st.portfolio.tuck)
        elbow, tip = forward_kinematics(pos, fold)
        if (pair_clearance(pos, elbow, tip, graph.pairs) < 0).any():
            return None, "folded poses collide"
        with Workers(st.schedule.workers) as pool:
            if pool.parallel(2):
                alone = replace(st, schedule=replace(st.schedule, workers=1))
                job = pool.submit(retract, scenario, graph, alone, fold, st.schedule.workers)
                extended = phase(scenario, graph, st, fold, goal, fold)
                (t_a, q_a), r_detail, unfolded = job.result()
            else:
                (t_a, q_a), r_detail, unfolded = retract(scenario, graph, st, fold)
                extended = phase(scenario, graph, st, fold, goal, fold)
        notes = [f"retract: {r_detail}"]
        if len(unfolded):       # they stay on their starts: the extend starts them there
            fold[unfolded] = scenario.start[unfolded]
            goal = goal.copy()
            goal[unfolded] = scenario.start[unfolded]
            goal, waiting = clear_ends(pos, graph, goal, fold, unfolded)
            notes.append(f"extend went on with {len(unfolded)} positioners left unfolded"
                         + (f" and {len(waiting)} whose goals they cover left folded"
                            if len(waiting) else ""))
            extended = phase(scenario, graph, st, fold, goal, fold,
                             rested(pos, extended.search, unfolded, scenario.start))
        if extended.grid is None:
            raise RuntimeError("extend phase without a grid")
        t_b, q_b = extended.grid
        notes.append(f"extend: {extended.detail}")
        times, q = joined(pos, (t_a, q_a), (t_b, q_b), st.timing.limit_margin)
        sums = f"retract {t_a[-1]:.2f} s + extend {t_b[-1]:.2f} s"
        times, q, more = tail(scenario, graph, st, (times, q), problem.goal)
        if more:
            notes.append(more)
            sums += f" + tail {times[-1] - t_a[-1] - t_b[-1]:.2f} s"
        return (table_from_grid(pos.ids, times, q),
                "; ".join(notes) + f"; {sums} = {times[-1]:.2f} s")
