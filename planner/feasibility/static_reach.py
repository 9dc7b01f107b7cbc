"""Can a positioner get from its start to its end pose around the things that never
move (fiducials and disabled arms), whatever the other positioners do?

Each joint space (alpha x beta, an interval of each: joints do not wrap) is cut into
cells of :data:`GRID_DEG`. A cell is *surely blocked* when the clearance at its centre
is below ``-delta``, with ``delta`` the farthest any point of the beta arm moves within
the cell (``((l_alpha + l_beta) h_alpha + l_beta h_beta) pi / 180`` for half-widths
``h``): then every pose of the cell collides. A continuous collision-free path visits a
chain of 8-adjacent cells, none surely blocked; so when the end cell is not in the
start cell's 8-connected component of cells that are not surely blocked, no path
exists. The answer "blocked" is therefore never wrong; "not blocked" may still need
the other positioners to make way.

The same cells give a lower bound on the time of a move that the fixed things force
off its straight line (:func:`static_move_times`): the shortest chain of cells not
surely blocked, each step between 8-adjacent cells costing the time of its longer
joint at full speed. Sampled every ``tau`` s (the least time a joint needs to cross
one cell), a continuous collision-free path of duration ``T`` visits cells that are
8-adjacent or equal from one sample to the next, so the cheapest chain costs at most
``(T / tau + 1) c`` (``c``: the dearest step); hence ``T >= (C / c - 1) tau``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from ..model.geometry import arms_at, segment_distance
from ..model.scenario import Scenario

#: Cell width of the joint-space grid (deg).
GRID_DEG = 1.0


def static_capsules(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray]:
    """The obstacles that never move, as capsules: ends a, b (S, 2) mm, radius (S,) mm
    and owner (S,), the disabled positioner's row (-1 for a fiducial, a capsule of
    length zero)."""
    pos, fid = scenario.positioners, scenario.fiducials
    off = np.flatnonzero(pos.disabled)
    elbow, tip = arms_at(scenario.start[off], pos.base[off], pos.alpha_offset[off],
                         pos.l_alpha[off], pos.l_beta[off])
    a = np.concatenate([elbow, fid.xy])
    b = np.concatenate([tip, fid.xy])
    radius = np.concatenate([pos.buffer[off], fid.radius])
    owner = np.concatenate([off, np.full(fid.f, -1, dtype=np.int64)])
    return a, b, radius, owner


def statically_blocked(scenario: Scenario, row: int, goal: np.ndarray,
                       capsules: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
                       ) -> bool:
    """Whether positioner ``row`` (not disabled) surely cannot move from its start to
    ``goal`` (2,) deg around the ``capsules`` (of :func:`static_capsules`); False
    where its start pose collides with them."""
    grid = _open_cells(scenario, row, goal, capsules)
    if grid is None:
        return False
    labels, _ = ndimage.label(grid.free, structure=np.ones((3, 3), dtype=bool))
    start, end = grid.cell(scenario.start[row]), grid.cell(goal)
    # A start pose that itself collides is another problem (the start check's).
    return bool(labels[start] != 0 and labels[start] != labels[end])


def static_move_times(scenario: Scenario, goal: np.ndarray, floor_s: float = 0.0,
                      coarse_deg: float = 2 * GRID_DEG) -> np.ndarray:
    """(N,) s: for each positioner whose straight move from its start to ``goal``
    (N, 2) deg meets the fixed capsules (:func:`static_capsules`), a lower bound on any
    move's duration around them at its speed limits (module docstring); 0 for the
    others (their straight move's own time bounds them), and for a goal no chain of
    open cells reaches (the check's business). Each is found on cells of
    ``coarse_deg`` first (cheaper, and looser by a few cells' time), and again on
    cells of :data:`GRID_DEG` where that exceeds ``floor_s`` (s): a bound that stays
    below the straight moves' needs no more work."""
    pos = scenario.positioners
    caps = static_capsules(scenario)
    out = np.zeros(pos.n)
    if not len(caps[2]):
        return out
    for row in np.flatnonzero(~pos.disabled):
        if np.abs(goal[row] - scenario.start[row]).max() <= 0:
            continue
        for cell_deg in (coarse_deg, GRID_DEG):
            grid = _open_cells(scenario, int(row), goal[row], caps, cell_deg)
            if grid is None:
                break
            out[row] = grid.least_time(scenario.start[row], goal[row], pos.vmax[row])
            if out[row] <= floor_s:
                break
    return out


class _Cells:
    """One positioner's joint-space cells: ``free`` (na, nb), True where not surely
    blocked; the ranges' lower ends a0, b0 and the half-widths ha, hb (deg)."""

    def __init__(self, free: np.ndarray, a0: float, b0: float, ha: float, hb: float) -> None:
        self.free, self.a0, self.b0, self.ha, self.hb = free, a0, b0, ha, hb

    def cell(self, q: np.ndarray) -> tuple[int, int]:
        na, nb = self.free.shape
        i = int(np.clip((q[0] - self.a0) // (2 * self.ha), 0, na - 1))
        j = int(np.clip((q[1] - self.b0) // (2 * self.hb), 0, nb - 1))
        return i, j

    def least_time(self, q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray) -> float:
        """The lower bound (s) on a move from q0 to q1 through open cells at joint
        speeds ``vmax`` (2,) deg/s (module docstring); 0 where no chain joins them."""
        na, nb = self.free.shape
        index = np.arange(na * nb).reshape(na, nb)
        cross = np.array([2 * self.ha / vmax[0], 2 * self.hb / vmax[1]])   # s per cell
        heads, tails, costs = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = index[:na - di, max(0, -dj):nb - max(0, dj)]
            b = index[di:, max(0, dj):nb + min(0, dj)]
            ok = self.free.reshape(-1)[a.reshape(-1)] & self.free.reshape(-1)[b.reshape(-1)]
            heads.append(a.reshape(-1)[ok])
            tails.append(b.reshape(-1)[ok])
            costs.append(np.full(int(ok.sum()), max(di * cross[0], abs(dj) * cross[1])))
        graph = sp.csr_matrix((np.concatenate(costs),
                               (np.concatenate(heads), np.concatenate(tails))),
                              shape=(na * nb, na * nb))
        start, end = index[self.cell(q0)], index[self.cell(q1)]
        chain = float(dijkstra(graph, directed=False, indices=int(start))[int(end)])
        if not np.isfinite(chain):
            return 0.0
        return max(0.0, (chain / float(cross.max()) - 1.0) * float(cross.min()))


def _open_cells(scenario: Scenario, row: int, goal: np.ndarray,
                capsules: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                cell_deg: float = GRID_DEG) -> _Cells | None:
    """Row ``row``'s cells (:class:`_Cells`) of about ``cell_deg``, or None where its
    straight move to ``goal`` is clear of the capsules near it (or none is near)."""
    pos = scenario.positioners
    a, b, radius, owner = capsules
    reach = pos.l_alpha[row] + pos.l_beta[row] + pos.buffer[row]
    near = np.flatnonzero((owner != row) & (np.minimum(
        np.linalg.norm(a - pos.base[row], axis=1),
        np.linalg.norm(b - pos.base[row], axis=1)) < reach + radius + _capsule_length(a, b)))
    if not near.size or _line_clear(scenario, row, goal, a[near], b[near], radius[near]):
        return None
    lo, hi = pos.alpha_range[row], pos.beta_range[row]
    na = max(1, int(np.ceil((lo[1] - lo[0]) / cell_deg)))
    nb = max(1, int(np.ceil((hi[1] - hi[0]) / cell_deg)))
    ha, hb = (lo[1] - lo[0]) / na / 2, (hi[1] - hi[0]) / nb / 2
    alpha = lo[0] + (2 * np.arange(na) + 1) * ha
    beta = hi[0] + (2 * np.arange(nb) + 1) * hb
    q = np.stack(np.meshgrid(alpha, beta, indexing="ij"), axis=-1).reshape(-1, 2)
    one = np.full(len(q), row)
    elbow, tip = arms_at(q, pos.base[one], pos.alpha_offset[one], pos.l_alpha[one],
                         pos.l_beta[one])
    d = segment_distance(elbow[:, None, :], tip[:, None, :], a[near][None], b[near][None])
    clear = (d - radius[near][None] - pos.buffer[row]).min(axis=1)
    delta = np.radians((pos.l_alpha[row] + pos.l_beta[row]) * ha + pos.l_beta[row] * hb)
    return _Cells((clear >= -delta).reshape(na, nb), lo[0], hi[0], ha, hb)


def _line_clear(scenario: Scenario, row: int, goal: np.ndarray, a: np.ndarray, b: np.ndarray,
                radius: np.ndarray) -> bool:
    """Whether the straight joint-space move to ``goal`` clears the capsules at every
    :data:`GRID_DEG` step (a path exists then, up to the sampling; never used to say
    "blocked")."""
    pos = scenario.positioners
    q0 = scenario.start[row]
    steps = max(2, int(np.ceil(np.abs(goal - q0).max() / GRID_DEG)) + 1)
    q = q0 + np.linspace(0.0, 1.0, steps)[:, None] * (goal - q0)
    one = np.full(steps, row)
    elbow, tip = arms_at(q, pos.base[one], pos.alpha_offset[one], pos.l_alpha[one],
                         pos.l_beta[one])
    d = segment_distance(elbow[:, None, :], tip[:, None, :], a[None], b[None])
    return bool((d - radius[None] - pos.buffer[row] >= 0).all())


def _capsule_length(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(b - a, axis=1)
