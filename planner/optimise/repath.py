"""Latecomers given new paths: a lattice search (:mod:`planner.lattice`) for each
positioner of a catch-up group, everybody else fixed at a verified table's motion.

The catch-up's SCP (:mod:`planner.catchup`) re-times a latecomer along its own
path, bent by at most its trust region per QP. Where that path is itself the
limit (a staged plan's goes through the folded pose, and the shortening cannot
always straighten it), no re-timing gets it home sooner. Here it gets a path
of any shape instead: the earliest lattice path from its start to its goal
through the table's motion of its neighbours, by the tier's end. The rows of a
group go one after another, the latest first, each against the new paths of
those before it. A path is a chain of Ruckig
rest-to-rest pieces sampled on the grid, so its knots keep the motor limits;
its clearances hold ``margin_mm`` at the grid's samples (less where the pair
starts or ends closer), and the tier's table is verified as it is written.
"""
from __future__ import annotations

import numpy as np

from ..io.export import CommandTable
from ..model.geometry import forward_kinematics, point_segment_distance, segment_distance
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Scenario
from ..search.lattice import LatticeSettings, Obstacles, search_path


def repath(scenario: Scenario, graph: NeighbourGraph, table: CommandTable, rows: np.ndarray,
           end_s: float, dt_s: float, margin_mm: float, lattice: LatticeSettings,
           limit_margin: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Lattice paths of ``rows`` (R,) of ``table`` (rows in positioner order), one
    after another in that order, that arrive by ``end_s`` (s), on a grid ``dt_s``
    apart from 0: its times (K,) s and knots (K, R, 2) deg (each row resting on
    its goal after it arrives), or None where one of them finds none."""
    pos = scenario.positioners
    horizon = max(2, int(np.ceil(table.makespan_s / dt_s - 1e-9)) + 1)
    times = dt_s * np.arange(horizon)
    deadline = int(np.floor(end_s / dt_s + 1e-9))
    mine = np.zeros((horizon, len(rows), 2))
    moved: dict[int, np.ndarray] = {}       # row -> its new path, for the rows after it
    arrive = 0
    for a, i in enumerate(rows.tolist()):
        knots = table.knots(i)[1]
        start, goal = knots[0], knots[-1]
        obs = _obstacles(scenario, graph, table, i, times, np.stack([start, goal]), margin_mm,
                         moved)
        path = search_path(pos, i, start, goal, obs, dt_s, deadline, horizon, lattice,
                           limit_margin)
        if path is None:
            return None
        mine[:, a] = moved[i] = path.q
        arrive = max(arrive, int(np.ceil(path.end_s / dt_s - 1e-9)))
    k = min(horizon - 1, arrive + 1)
    return times[:k + 1], mine[:k + 1]


def _obstacles(scenario: Scenario, graph: NeighbourGraph, table: CommandTable, i: int,
               times: np.ndarray, ends: np.ndarray, margin_mm: float,
               moved: dict[int, np.ndarray]) -> Obstacles:
    """Row i's neighbours at ``table``'s motion on the grid ``times`` (K,) s (those
    in ``moved`` on their new paths (K, 2) deg instead) and its fiducials, each
    kept ``margin_mm`` clear (less where row i's start or goal pose, ``ends``
    (2, 2) deg, is closer)."""
    pos, fid = scenario.positioners, scenario.fiducials
    nb = graph.neighbours(i)
    q = table.sample(times, nb)
    for c, j in enumerate(nb):
        if int(j) in moved:
            q[:, c] = moved[int(j)]
    elbow, tip = forward_kinematics(pos.subset(nb), q)
    e_i, t_i = forward_kinematics(pos.subset(np.array([i])), ends[:, None])   # (2, 1, 2)
    buffers = pos.buffer[i] + pos.buffer[nb]
    at_ends = segment_distance(e_i, t_i, elbow[[0, -1]], tip[[0, -1]]) - buffers  # (2, m)
    limit = np.minimum(margin_mm, at_ends.min(axis=0)) - 1e-9 + buffers
    f = graph.fiducial_pairs[graph.fiducial_pairs[:, 0] == i, 1]
    xy = fid.xy[f].reshape(-1, 2)
    room = fid.radius[f] + pos.buffer[i]
    f_ends = point_segment_distance(xy[None], e_i, t_i) - room              # (2, f)
    f_limit = np.minimum(margin_mm, f_ends.min(axis=0, initial=np.inf)) - 1e-9 + room
    return Obstacles(elbow, tip, limit, pos.l_beta[nb], xy, f_limit)
