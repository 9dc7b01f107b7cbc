"""Kinematics and distances, vectorised over positioners (and leading axes).

Joint vectors ``q`` have shape (..., N, 2) in degrees, columns (alpha, beta).
Positions are mm in the focal-plane frame. The beta arm is the segment
elbow -> tip, inflated by the positioner's collision buffer (a capsule).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .scenario import RANGE_TOL_DEG, Positioners

DEG = np.pi / 180.0
#: A target this far (mm) outside the reachable annulus still counts as on its edge.
REACH_TOL_MM = 1e-6
#: Squared length (mm^2) below which a segment is treated as a point.
_DEGENERATE_MM2 = 1e-18


def forward_kinematics(pos: Positioners, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and tip positions (..., N, 2) mm for joints ``q`` (..., N, 2) deg."""
    return arms_at(q, pos.base, pos.alpha_offset, pos.l_alpha, pos.l_beta)


def arms_at(q: np.ndarray, base: np.ndarray, alpha_offset: np.ndarray, l_alpha: np.ndarray,
            l_beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_kinematics` of joints ``q`` (..., 2) deg, each of an arm
    with its own base (..., 2) mm, alpha offset (...) deg and lengths (...) mm
    (broadcast against q's leading axes: e.g. a row's parameters per sample)."""
    q = np.asarray(q, dtype=float)
    a = (q[..., 0] + alpha_offset) * DEG
    ab = a + q[..., 1] * DEG
    elbow = base + l_alpha[..., None] * np.stack([np.cos(a), np.sin(a)], axis=-1)
    tip = elbow + l_beta[..., None] * np.stack([np.cos(ab), np.sin(ab)], axis=-1)
    return elbow, tip


def tip_jacobian(pos: Positioners, q: np.ndarray) -> np.ndarray:
    """d(tip)/d(alpha, beta), shape (..., N, 2, 2) in mm/deg: ``J[..., i, xy, joint]``."""
    q = np.asarray(q, dtype=float)
    a = (q[..., 0] + pos.alpha_offset) * DEG
    ab = a + q[..., 1] * DEG
    la, lb = pos.l_alpha, pos.l_beta
    dbeta = np.stack([-lb * np.sin(ab), lb * np.cos(ab)], axis=-1) * DEG
    dalpha = np.stack([-la * np.sin(a), la * np.cos(a)], axis=-1) * DEG + dbeta
    return np.stack([dalpha, dbeta], axis=-1)


def wrap_into_range(angle: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    near: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Shift ``angle`` (deg) by a multiple of 360 into ``[lo, hi]``.

    Where several shifts fit, the one closest to ``near`` (default: the range
    centre) wins. Returns ``(wrapped, ok)``; ``ok`` is False where none fits.
    """
    angle = np.asarray(angle, dtype=float)
    cand = angle[..., None] + 360.0 * np.arange(-2, 3)
    lo_, hi_ = np.asarray(lo)[..., None], np.asarray(hi)[..., None]
    valid = (cand >= lo_ - RANGE_TOL_DEG) & (cand <= hi_ + RANGE_TOL_DEG)
    ref = (np.asarray(lo) + np.asarray(hi)) / 2.0 if near is None else np.asarray(near)
    cost = np.where(valid, np.abs(cand - np.asarray(ref)[..., None]), np.inf)
    pick = np.take_along_axis(cand, np.argmin(cost, axis=-1)[..., None], axis=-1)[..., 0]
    return np.clip(pick, lo, hi), valid.any(axis=-1)


@dataclass(frozen=True)
class IKSolution:
    """Both inverse-kinematics branches for N tips.

    q (N, 2, 2) deg as ``[i, branch, joint]``: branch 0 has sin(beta) >= 0,
    branch 1 sin(beta) <= 0; NaN where the branch does not exist.
    allowed (N, 2): the branch exists and fits the joint ranges.
    in_annulus (N,): the tip lies within the arm's reach.
    """

    q: np.ndarray
    allowed: np.ndarray
    in_annulus: np.ndarray

    @property
    def reachable(self) -> np.ndarray:
        """(N,) bool: at least one branch is allowed."""
        return np.asarray(self.allowed.any(axis=1))


def inverse_kinematics(pos: Positioners, xy: np.ndarray,
                       near: np.ndarray | None = None) -> IKSolution:
    """Joint solutions putting each tip on ``xy`` (N, 2) mm.

    ``near`` (N, 2) deg picks, where a joint range admits several 360-degree
    shifts, the one closest to it (e.g. the start pose).
    """
    la, lb = pos.l_alpha, pos.l_beta
    p = np.asarray(xy, dtype=float) - pos.base
    r = np.hypot(p[:, 0], p[:, 1])
    in_annulus = (r >= np.abs(la - lb) - REACH_TOL_MM) & (r <= la + lb + REACH_TOL_MM)
    cos_b = np.clip((r**2 - la**2 - lb**2) / (2.0 * la * lb), -1.0, 1.0)
    b0 = np.arccos(cos_b)
    q = np.empty((pos.n, 2, 2))
    allowed = np.empty((pos.n, 2), dtype=bool)
    for branch, b in enumerate((b0, -b0)):
        a = np.arctan2(p[:, 1], p[:, 0]) - np.arctan2(lb * np.sin(b), la + lb * np.cos(b))
        alpha_raw = a / DEG - pos.alpha_offset
        alpha, ok_a = wrap_into_range(alpha_raw, pos.alpha_range[:, 0], pos.alpha_range[:, 1],
                                      None if near is None else near[:, 0])
        beta, ok_b = wrap_into_range(b / DEG, pos.beta_range[:, 0], pos.beta_range[:, 1],
                                     None if near is None else near[:, 1])
        q[:, branch, 0] = np.where(in_annulus, alpha, np.nan)
        q[:, branch, 1] = np.where(in_annulus, beta, np.nan)
        allowed[:, branch] = in_annulus & ok_a & ok_b
    # At full extension or full fold both branches coincide: keep only one.
    same = np.isclose(b0, 0.0, atol=1e-12) | np.isclose(b0, np.pi, atol=1e-12)
    allowed[:, 1] &= ~(same & allowed[:, 0])
    return IKSolution(q=q, allowed=allowed, in_annulus=in_annulus)


def _clip01(x: np.ndarray) -> np.ndarray:
    """x clipped into [0, 1] (two ufuncs: np.clip's wrapper costs more on the small
    arrays of the searches)."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def segment_closest(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray,
                    q1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of segments p0-p1 and q0-q1 (arrays (..., 2) mm).

    Returns ``(distance, s, t)``: the distance (...) mm and the parameters in
    [0, 1] of the closest points ``p0 + s (p1 - p0)`` and ``q0 + t (q1 - q0)``.
    Degenerate (zero-length) segments are handled as points.
    """
    p0, p1, q0, q1 = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (p0, p1, q0, q1)))
    # Components, not einsum: these run on many small arrays in the searches.
    d1x, d1y = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    d2x, d2y = q1[..., 0] - q0[..., 0], q1[..., 1] - q0[..., 1]
    rx, ry = p0[..., 0] - q0[..., 0], p0[..., 1] - q0[..., 1]
    a = d1x * d1x + d1y * d1y
    e = d2x * d2x + d2y * d2y
    f = d2x * rx + d2y * ry
    c = d1x * rx + d1y * ry
    b = d1x * d2x + d1y * d2y
    a_ok, e_ok = a > _DEGENERATE_MM2, e > _DEGENERATE_MM2
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    denom_ok = denom > _DEGENERATE_MM2 * np.maximum(a * e, _DEGENERATE_MM2)
    s = np.where(denom_ok, _clip01((b * f - c * e) / np.where(denom_ok, denom, 1.0)), 0.0)
    t = (b * s + f) / e_safe
    s = np.where(t < 0, _clip01(-c / a_safe), np.where(t > 1, _clip01((b - c) / a_safe), s))
    t = _clip01(t)
    # Degenerate cases: a point against a segment, or two points.
    s = np.where(~a_ok, 0.0, np.where(~e_ok, _clip01(-c / a_safe), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, _clip01(f / e_safe), t))
    gx = rx + s * d1x - t * d2x
    gy = ry + s * d1y - t * d2y
    dist = np.hypot(gx, gy)
    # Nearly parallel segments: the branch above fixes s = 0 and may miss the true
    # minimum by ~angle x length. Two non-crossing segments are closest at an
    # endpoint of one of them, so the endpoint distances make it exact there.
    near = np.flatnonzero(np.ravel(~denom_ok & a_ok & e_ok))
    if near.size:
        fp0, fp1 = p0.reshape(-1, 2)[near], p1.reshape(-1, 2)[near]
        fq0, fq1 = q0.reshape(-1, 2)[near], q1.reshape(-1, 2)[near]
        ends = np.minimum.reduce([point_segment_distance(fp0, fq0, fq1),
                                  point_segment_distance(fp1, fq0, fq1),
                                  point_segment_distance(fq0, fp0, fp1),
                                  point_segment_distance(fq1, fp0, fp1)])
        flat = dist.reshape(-1).copy()
        flat[near] = np.minimum(flat[near], ends)
        dist = flat.reshape(dist.shape)
    return dist, s, t


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray,
                     q1: np.ndarray) -> np.ndarray:
    """Distance (...) mm between segments p0-p1 and q0-q1 (arrays (..., 2) mm,
    broadcast): :func:`planner.kernels.segment_distance`, compiled (the same
    distance as :func:`segment_closest`'s, in one pass)."""
    return kernels.segment_distance(p0, p1, q0, q1)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (...) mm from points ``p`` to segments a-b (arrays (..., 2) mm)."""
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    px, py = p[..., 0] - a[..., 0], p[..., 1] - a[..., 1]
    dd = dx * dx + dy * dy
    t = _clip01((px * dx + py * dy) / np.where(dd > _DEGENERATE_MM2, dd, 1.0))
    return np.hypot(px - t * dx, py - t * dy)


def capsule_cover(elbow: np.ndarray, tip: np.ndarray, buffer: np.ndarray,
                  excess_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discs whose union covers each capsule (segment elbow (S, 2) -> tip (S, 2) mm
    inflated by ``buffer`` (S,) mm), each at most ``excess_mm`` wider than the capsule.

    Centres sit on the segment at spacing ``s = sqrt(8 b e)`` (ends included), radius
    ``sqrt(b^2 + (s/2)^2) <= b + e``: every point of the capsule lies within that of a
    centre, so an arm clear of every disc is clear of the capsule. Returns centres
    (D, 2) mm, radii (D,) mm and the capsule (D,) each disc belongs to."""
    if excess_mm <= 0:
        raise ValueError("capsule_cover: excess_mm must be > 0")
    xy, radius, owner = [], [], []
    for k in range(len(buffer)):
        b = float(buffer[k])
        spacing = np.sqrt(8.0 * b * excess_mm)
        length = float(np.linalg.norm(tip[k] - elbow[k]))
        count = max(2, int(np.ceil(length / spacing)) + 1)
        f = np.linspace(0.0, 1.0, count)[:, None]
        xy.append(elbow[k] + f * (tip[k] - elbow[k]))
        step = length / (count - 1)
        radius.append(np.full(count, np.sqrt(b * b + step * step / 4.0)))
        owner.append(np.full(count, k, dtype=np.int64))
    if not xy:
        return np.empty((0, 2)), np.empty(0), np.empty(0, dtype=np.int64)
    return np.concatenate(xy), np.concatenate(radius), np.concatenate(owner)


def kernel_arms(pos: Positioners) -> np.ndarray:
    """(N, 6): each positioner's base x, y (mm), alpha offset (deg), l_alpha,
    l_beta and collision buffer (mm), the rows the compiled kernels read
    (:func:`planner.kernels.arm_xy` takes the first five)."""
    return np.column_stack([pos.base, pos.alpha_offset, pos.l_alpha, pos.l_beta, pos.buffer])


def kernel_fiducials(xy: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(F, 3): each fiducial's x, y and radius (mm), the rows the compiled
    kernels read (fiducials xy (F, 2), radius (F,))."""
    return np.column_stack([xy, radius]) if len(radius) else np.zeros((0, 3))


def pair_clearance(pos: Positioners, elbow: np.ndarray, tip: np.ndarray, pairs: np.ndarray,
                   exact_below: np.ndarray | float | None = None) -> np.ndarray:
    """Capsule clearance (..., P) mm of positioner pairs (P, 2): distance between
    beta-arm segments minus the two buffers; negative means collision.

    With ``exact_below`` (mm, scalar or (P,)), pairs
    certainly clearer than that get a cheap lower bound (>= it) instead of their
    exact clearance (see :func:`pair_distance_bounded`)."""
    i, j = pairs[:, 0], pairs[:, 1]
    both = pos.buffer[i] + pos.buffer[j]
    if exact_below is None:
        d = segment_distance(elbow[..., i, :], tip[..., i, :], elbow[..., j, :], tip[..., j, :])
    else:
        d, _ = pair_distance_bounded(elbow, tip, pairs, exact_below + both)
    return d - both


def fiducial_clearance(pos: Positioners, elbow: np.ndarray, tip: np.ndarray,
                       fid_xy: np.ndarray, fid_radius: np.ndarray,
                       fid_pairs: np.ndarray) -> np.ndarray:
    """Clearance (..., K) mm between beta arms and fiducials for pairs (K, 2)
    ``[positioner row, fiducial row]``; negative means collision."""
    i, k = fid_pairs[:, 0], fid_pairs[:, 1]
    d = point_segment_distance(fid_xy[k], elbow[..., i, :], tip[..., i, :])
    return d - pos.buffer[i] - fid_radius[k]


def pair_distance_bounded(elbow: np.ndarray, tip: np.ndarray, pairs: np.ndarray,
                          cutoff: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Beta-arm segment distances (..., P) mm of ``pairs`` (elbow, tip (..., N, 2)
    mm), exact where they may be below ``cutoff`` (mm, scalar or (P,)), elsewhere
    a lower bound that is >= cutoff.

    The bound: every point of a segment lies within half its length of its
    midpoint, so dist >= |m_i - m_j| - h_i - h_j. Returns ``(distance, exact)``.
    """
    lead = elbow.shape[:-2]
    e2 = np.ascontiguousarray(elbow, dtype=float).reshape(-1, *elbow.shape[-2:])
    t2 = np.ascontiguousarray(tip, dtype=float).reshape(-1, *tip.shape[-2:])
    cut = np.ascontiguousarray(np.broadcast_to(np.asarray(cutoff, dtype=float), len(pairs)))
    pairs = np.asarray(pairs, dtype=np.int64)
    dist, exact = kernels.bounded_distances(e2, t2, np.ascontiguousarray(pairs[:, 0]),
                                            np.ascontiguousarray(pairs[:, 1]), cut)
    return dist.reshape(*lead, len(pairs)), exact.reshape(*lead, len(pairs))


def elbow_jacobian(pos: Positioners, q: np.ndarray) -> np.ndarray:
    """d(elbow)/d(alpha, beta), shape (..., N, 2, 2) in mm/deg (the beta column is 0)."""
    q = np.asarray(q, dtype=float)
    a = (q[..., 0] + pos.alpha_offset) * DEG
    jac = np.zeros(q.shape[:-1] + (2, 2))
    jac[..., 0, 0] = -pos.l_alpha * np.sin(a) * DEG
    jac[..., 1, 0] = pos.l_alpha * np.cos(a) * DEG
    return jac


def capsule_distance_gradient(pos: Positioners, q_i: np.ndarray, q_j: np.ndarray,
                              rows_i: np.ndarray, rows_j: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Beta-arm segment distance r (P,) mm between positioner rows_i at joints q_i
    (P, 2) deg and rows_j at q_j, and dr/dtheta_i, dr/dtheta_j (P, 2) mm/deg
    (envelope theorem at the closest points; a touching pair gets the direction
    between the bases)."""
    pi, pj = pos.subset(rows_i), pos.subset(rows_j)
    ei, ti = forward_kinematics(pi, q_i)
    ej, tj = forward_kinematics(pj, q_j)
    r, s, t = segment_closest(ei, ti, ej, tj)
    gap = (ei + s[:, None] * (ti - ei)) - (ej + t[:, None] * (tj - ej))
    fallback = pi.base - pj.base
    ok = r > 1e-12
    n = np.where(ok[:, None], gap / np.where(ok, r, 1.0)[:, None],
                 fallback / np.maximum(np.linalg.norm(fallback, axis=1, keepdims=True), 1e-12))
    jac_i = ((1 - s)[:, None, None] * elbow_jacobian(pi, q_i)
             + s[:, None, None] * tip_jacobian(pi, q_i))
    jac_j = ((1 - t)[:, None, None] * elbow_jacobian(pj, q_j)
             + t[:, None, None] * tip_jacobian(pj, q_j))
    return r, np.einsum("pk,pkj->pj", n, jac_i), -np.einsum("pk,pkj->pj", n, jac_j)
