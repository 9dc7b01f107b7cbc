"""Clearances of a field trajectory: capsule distances minus the buffers, at knots and
midpoints (the motors interpolate linearly between knots), for given neighbour pairs."""
from __future__ import annotations

import numpy as np

from ..model.geometry import fiducial_clearance, forward_kinematics, pair_clearance
from ..model.scenario import Fiducials, Positioners
from .settings import RefineSettings

#: Clearances (mm) above which :func:`clearances` may give a lower bound instead
#: of the exact value (refinement raises it to its near_mm and twice its margin
#: when they are larger).
EXACT_BELOW_MM = 5.0


#: Samples x pairs (or positioners) per chunk of :func:`clearances` (its temporary
#: arrays stay at tens of MB however large the field and the trajectory).
CHUNK_ELEMENTS = 1 << 19


def clearances(pos: Positioners, q: np.ndarray, pairs: np.ndarray,
               exact_below: float = EXACT_BELOW_MM) -> np.ndarray:
    """(2K - 1, P) capsule clearances at the knots and the midpoints between them:
    exact below ``exact_below`` mm, elsewhere a lower bound of at least that.
    Computed in chunks of samples, for the positioners of ``pairs`` only."""
    n_h = 2 * len(q) - 1
    if not len(pairs):
        return np.empty((n_h, 0))
    rows, local = np.unique(pairs, return_inverse=True)
    local = local.reshape(pairs.shape)
    sub = pos.subset(rows)
    out = np.empty((n_h, len(pairs)))
    chunk = max(1, CHUNK_ELEMENTS // max(len(pairs), len(rows), 1))
    for h0 in range(0, n_h, chunk):
        h = np.arange(h0, min(n_h, h0 + chunk))
        elbow, tip = forward_kinematics(sub, sample_poses(q, h, rows))
        out[h0:h0 + len(h)] = pair_clearance(sub, elbow, tip, local, exact_below=exact_below)
    return out


def sample_poses(q: np.ndarray, h: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(H, R, 2) deg: the poses of ``rows`` at samples h of q (K, N, 2): h = 2k is
    knot k, h = 2k + 1 the midpoint after it (0.5 (a + a) == a exactly)."""
    cols = rows[None, :]     # (index both axes at once: no copy of every row)
    return 0.5 * (q[(h // 2)[:, None], cols] + q[((h + 1) // 2)[:, None], cols])


def exact_rows_below(st: RefineSettings) -> float:
    return max(EXACT_BELOW_MM, st.near_mm, 2.0 * st.margin_mm)


def needed_clearance(pos: Positioners, q: np.ndarray, pairs: np.ndarray,
                     margin: float) -> np.ndarray:
    """(P,) mm: the clearance demanded of each pair, the margin or less where a
    fixed end (first or last knot) is closer than that."""
    ends = clearances(pos, q[[0, -1]], pairs, max(EXACT_BELOW_MM, 2.0 * margin))[[0, 2]]
    return np.clip(ends.min(axis=0), 0.0, margin)


def fiducial_rows(pos: Positioners, fiducials: Fiducials, fid_pairs: np.ndarray,
                  q: np.ndarray) -> np.ndarray:
    """Rows whose beta arm in q (K, N, 2) deg, at a knot or a midpoint, comes closer to
    a fiducial of ``fid_pairs`` (rows [positioner, fiducial]) than its buffer plus the
    fiducial's radius, less what it had at its first or last knot (a pose the plan is
    given, not one it chose)."""
    if not len(fid_pairs):
        return np.zeros(0, dtype=np.int64)
    rows = np.unique(fid_pairs[:, 0])
    local = np.searchsorted(rows, fid_pairs[:, 0])
    sub = pos.subset(rows)
    pairs = np.column_stack([local, fid_pairs[:, 1]])
    poses = sample_poses(q, np.arange(2 * len(q) - 1), rows)
    elbow, tip = forward_kinematics(sub, poses)
    clear = fiducial_clearance(sub, elbow, tip, fiducials.xy, fiducials.radius, pairs)
    floor = np.minimum(0.0, np.minimum(clear[0], clear[-1])) - 1e-9
    return np.unique(fid_pairs[(clear < floor).any(axis=0), 0])
