"""Tiled scheduling of large fields: the field is cut into compact tiles of
about ``ScheduleSettings.tile_size`` positioners, each tile is scheduled on its own (side by side in
worker processes), and the schedule of the whole field then goes on from their
union, where only the seams between tiles are left to repair.

The search inside a tile is the one of :func:`planner.schedule.schedule`, whose
cost per positioner does not depend on the field's size; the tiles are
independent, so they use every worker. The cut depends only on the bases, not
on the number of workers.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..model.neighbours import NeighbourGraph
from ..model.scenario import Fiducials, Positioners
from ..workers import Workers, run_all
from .schedule import schedule
from .settings import ScheduleResult, ScheduleSettings


def tile_rows(base: np.ndarray, count: int) -> list[np.ndarray]:
    """Rows of ``base`` (N, 2) mm cut into ``count`` (at most N) compact tiles of sizes that
    differ by at most one: recursive cuts across the longer side of each piece,
    at the split that gives its halves their share of the tiles."""
    def cut(rows: np.ndarray, k: int) -> list[np.ndarray]:
        if k <= 1:
            return [np.sort(rows)]
        xy = base[rows]
        axis = int(np.argmax(np.ptp(xy, axis=0)))
        order = rows[np.argsort(xy[:, axis], kind="stable")]
        half = k // 2
        at = int(round(len(rows) * half / k))
        return cut(order[:at], half) + cut(order[at:], k - half)
    return cut(np.arange(len(base)), max(1, min(count, len(base))))


def tile_count(n: int, tile_size: int) -> int:
    """Tiles of a field of ``n`` positioners (1: not cut: fewer than twice
    ``tile_size``), an even number: tiles take about the same time, so an odd
    count leaves one of two workers idle for the last."""
    return 1 if n < 2 * tile_size else 2 * int(round(n / (2 * tile_size)))


def schedule_tiled(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials,
                   start: np.ndarray, goal: np.ndarray, lower_bound_s: float,
                   settings: ScheduleSettings) -> ScheduleResult:
    """:func:`planner.schedule.schedule` of the whole field, from the schedules
    of its tiles (:func:`tile_count` of them; one: the plain search). The tiles
    use the field's deadlines (``lower_bound_s``) and run in ``settings.workers``
    processes."""
    count = tile_count(pos.n, settings.tile_size)
    if count == 1:
        return schedule(pos, graph, fiducials, start, goal, lower_bound_s, settings)
    tiles = tile_rows(pos.base, count)
    alone = replace(settings, workers=1, tighten_rows=0)   # (the search of the union does)
    with Workers(settings.workers) as pool:
        args = [(pos.subset(rows), graph.subgraph(rows)[0], fiducials, start[rows], goal[rows],
                 lower_bound_s, alone) for rows in tiles]
        results = run_all(pool, schedule, args)
    return schedule(pos, graph, fiducials, start, goal, lower_bound_s, settings,
                    parts=list(zip(tiles, results, strict=True)))
