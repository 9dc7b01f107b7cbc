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
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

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
    pos = scenario.positioners
    a, b, radius, owner = capsules
    reach = pos.l_alpha[row] + pos.l_beta[row] + pos.buffer[row]
    near = np.flatnonzero((owner != row) & (np.minimum(
        np.linalg.norm(a - pos.base[row], axis=1),
        np.linalg.norm(b - pos.base[row], axis=1)) < reach + radius + _capsule_length(a, b)))
    if not near.size or _line_clear(scenario, row, goal, a[near], b[near], radius[near]):
        return False
    lo, hi = pos.alpha_range[row], pos.beta_range[row]
    na = max(1, int(np.ceil((lo[1] - lo[0]) / GRID_DEG)))
    nb = max(1, int(np.ceil((hi[1] - hi[0]) / GRID_DEG)))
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
    free = (clear >= -delta).reshape(na, nb)
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    start = _cell(scenario.start[row], lo[0], hi[0], ha, hb, na, nb)
    end = _cell(goal, lo[0], hi[0], ha, hb, na, nb)
    # A start pose that itself collides is another problem (the start check's).
    return bool(labels[start] != 0 and labels[start] != labels[end])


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


def _cell(q: np.ndarray, a0: float, b0: float, ha: float, hb: float, na: int,
          nb: int) -> tuple[int, int]:
    i = int(np.clip((q[0] - a0) // (2 * ha), 0, na - 1))
    j = int(np.clip((q[1] - b0) // (2 * hb), 0, nb - 1))
    return i, j
