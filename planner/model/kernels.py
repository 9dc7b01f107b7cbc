"""Compiled (numba) kernels for the hot loops of the searches: exact distances
between the 2-D segments of beta arms (and from a point to one), and the
"closer than a limit at some sample" test of candidate motions against their
neighbours; the verification's sweep of each pair along its own knot times
(:func:`sweep_pairs`); and the formatting
of command-table rows (:func:`format_rows`, what ``printf`` would write).

Each kernel does in one pass, without temporaries, what the numpy expressions
of :mod:`planner.geometry` do with a dozen; the first call compiles (about a
second) and the result is cached beside this file.
"""
from __future__ import annotations

import math

import numba
import numpy as np

#: Squared length (mm^2) below which a segment counts as a point.
_POINT_MM2 = 1e-18


@numba.njit(cache=True, inline="always")
def point_segment_xy(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx, dy = bx - ax, by - ay
    ux, uy = px - ax, py - ay
    dd = dx * dx + dy * dy
    # Divisors are never 0 (here or below): the compiler may evaluate both sides
    # of a branch, and a NaN so made raises numpy's invalid-value warning.
    t = min(max((ux * dx + uy * dy) / max(dd, _POINT_MM2), 0.0), 1.0)
    return math.hypot(ux - t * dx, uy - t * dy)


#: Degrees to radians (the value of :data:`planner.geometry.DEG`).
_DEG = math.pi / 180.0


@numba.njit(cache=True, inline="always")
def arm_xy(base_x: float, base_y: float, offset: float, l_alpha: float, l_beta: float,
           qa: float, qb: float) -> tuple[float, float, float, float]:
    """Elbow and tip (mm) of a positioner at base (base_x, base_y) mm with alpha
    offset (deg) and arm lengths (mm) at joints qa, qb (deg): the operations of
    :func:`planner.geometry.forward_kinematics` in the same order, so the same
    values."""
    a = (qa + offset) * _DEG
    ab = a + qb * _DEG
    ex = base_x + l_alpha * math.cos(a)
    ey = base_y + l_alpha * math.sin(a)
    return ex, ey, ex + l_beta * math.cos(ab), ey + l_beta * math.sin(ab)


@numba.njit(cache=True)
def segment_distance_xy(p0x: float, p0y: float, p1x: float, p1y: float,
                        q0x: float, q0y: float, q1x: float, q1y: float) -> float:
    """Distance (mm) between segments p0-p1 and q0-q1 in the plane: 0 where they
    cross, else the least distance from an end point of one to the other (two
    segments that do not cross are closest at an end point of one of them)."""
    d1x, d1y = p1x - p0x, p1y - p0y
    d2x, d2y = q1x - q0x, q1y - q0y
    denom = d1x * d2y - d1y * d2x
    safe = denom if denom != 0.0 else 1.0
    rx, ry = q0x - p0x, q0y - p0y
    s = (rx * d2y - ry * d2x) / safe
    t = (rx * d1y - ry * d1x) / safe
    if denom != 0.0 and 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
        return 0.0
    return min(min(point_segment_xy(p0x, p0y, q0x, q0y, q1x, q1y),
                   point_segment_xy(p1x, p1y, q0x, q0y, q1x, q1y)),
               min(point_segment_xy(q0x, q0y, p0x, p0y, p1x, p1y),
                   point_segment_xy(q1x, q1y, p0x, p0y, p1x, p1y)))


@numba.vectorize(["float64(float64, float64, float64, float64, float64, float64, float64, "
                  "float64)"], cache=True)
def _segment_distance_ufunc(p0x: float, p0y: float, p1x: float, p1y: float, q0x: float,
                             q0y: float, q1x: float, q1y: float) -> float:
    return segment_distance_xy(p0x, p0y, p1x, p1y, q0x, q0y, q1x, q1y)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                     ) -> np.ndarray:
    """Distance (...) mm between segments p0-p1 and q0-q1 (arrays (..., 2) mm,
    broadcast against each other)."""
    p0, p1, q0, q1 = (np.asarray(x, dtype=float) for x in (p0, p1, q0, q1))
    return _segment_distance_ufunc(p0[..., 0], p0[..., 1], p1[..., 0], p1[..., 1],
                                   q0[..., 0], q0[..., 1], q1[..., 0], q1[..., 1])


#: Margin (mm) by which the arms stay further apart at a sample that
#: :func:`closer_any` (or the lattice search's pose tests) skips than at which
#: it would look, against rounding.
SKIP_MARGIN_MM = 1e-9


@numba.njit(cache=True)
def _travel(e: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, T), (A, T) mm: how far the midpoint, and either end, of each arm a
    (elbow e, tip t (A, T, 2)) has moved by each sample, summed step by step
    (a little over, against rounding): by the triangle inequality no further
    between samples s < u than travel[u] - travel[s]."""
    n_a, n_t = e.shape[0], e.shape[1]
    mid = np.zeros((n_a, n_t))
    end = np.zeros((n_a, n_t))
    for a in range(n_a):
        m_sum, e_sum = 0.0, 0.0
        for k in range(n_t - 1):
            ex, ey = e[a, k + 1, 0] - e[a, k, 0], e[a, k + 1, 1] - e[a, k, 1]
            tx, ty = t[a, k + 1, 0] - t[a, k, 0], t[a, k + 1, 1] - t[a, k, 1]
            mx, my = 0.5 * (ex + tx), 0.5 * (ey + ty)
            m2, e2 = mx * mx + my * my, max(ex * ex + ey * ey, tx * tx + ty * ty)
            if m2 > 0.0:                                  # at rest: no travel
                m_sum += math.sqrt(m2) * (1.0 + 1e-9) + 1e-12
            if e2 > 0.0:
                e_sum += math.sqrt(e2) * (1.0 + 1e-9) + 1e-12
            mid[a, k + 1], end[a, k + 1] = m_sum, e_sum
    return mid, end


@numba.njit(cache=True, inline="always")
def _after(travel_a: np.ndarray, travel_b: np.ndarray, s: int, gap: float) -> int:
    """The first sample u > s at which two arms, ``gap`` (mm) over their limit at
    sample s, can have closed it: where their summed travel (see :func:`_travel`)
    since s first reaches it (T if it never does)."""
    n_t = len(travel_a)
    target = travel_a[s] + travel_b[s] + gap - SKIP_MARGIN_MM
    if travel_a[n_t - 1] + travel_b[n_t - 1] < target:
        return n_t
    lo, hi = s + 1, n_t - 1
    while lo < hi:
        m = (lo + hi) >> 1
        if travel_a[m] + travel_b[m] >= target:
            hi = m
        else:
            lo = m + 1
    return lo


@numba.njit(cache=True)
def closer_any(ea: np.ndarray, ta: np.ndarray, eb: np.ndarray, tb: np.ndarray,
               half: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """(A, B) bool: arm a (elbow ea, tip ta (A, T, 2) mm) comes closer than
    limit[b] mm to arm b (eb, tb (B, T, 2)) at some sample; half[b] (mm) bounds
    the two arms' half lengths summed (segments whose midpoints are further apart
    than half + limit cannot be closer). Stops at the first such sample. After a
    sample where the arms are apart by more than that, the samples at which they
    cannot have closed the gap yet are skipped (every point of a segment moves at
    most as far as its ends; the midpoint test by its midpoints' travel; see
    :func:`_after`): none of them could be closer, so the answer is that of
    looking at every sample."""
    n_a, n_t, n_b = ea.shape[0], ea.shape[1], eb.shape[0]
    out = np.zeros((n_a, n_b), dtype=np.bool_)
    mid_a, end_a = _travel(ea, ta)
    mid_b, end_b = _travel(eb, tb)
    for b in range(n_b):
        reach = half[b] + limit[b]
        reach2 = reach * reach
        for a in range(n_a):
            t = 0
            while t < n_t:
                mx = 0.5 * (ea[a, t, 0] + ta[a, t, 0] - eb[b, t, 0] - tb[b, t, 0])
                my = 0.5 * (ea[a, t, 1] + ta[a, t, 1] - eb[b, t, 1] - tb[b, t, 1])
                gap2 = mx * mx + my * my
                if gap2 >= reach2:
                    t = _after(mid_a[a], mid_b[b], t, math.sqrt(gap2) - reach)
                    continue
                d = segment_distance_xy(ea[a, t, 0], ea[a, t, 1], ta[a, t, 0], ta[a, t, 1],
                                        eb[b, t, 0], eb[b, t, 1], tb[b, t, 0], tb[b, t, 1])
                if d < limit[b]:
                    out[a, b] = True
                    break
                t = _after(end_a[a], end_b[b], t, d - limit[b])
    return out


@numba.njit(cache=True)
def closer_rows(ea: np.ndarray, ta: np.ndarray, elbow: np.ndarray, tip: np.ndarray,
                rows: np.ndarray, half: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """:func:`closer_any` against arms b = rows[b] of a field's arms elbow, tip
    (T, N, 2) mm (each gathered once into a buffer, not by the caller)."""
    n_t = ea.shape[1]
    eb = np.empty((len(rows), n_t, 2))
    tb = np.empty((len(rows), n_t, 2))
    for b in range(len(rows)):
        for t in range(n_t):
            for c in range(2):
                eb[b, t, c] = elbow[t, rows[b], c]
                tb[b, t, c] = tip[t, rows[b], c]
    return closer_any(ea, ta, eb, tb, half, limit)


@numba.njit(cache=True)
def motion_arms(samples: np.ndarray, delta: np.ndarray, q0: np.ndarray, kind: np.ndarray,
                start: np.ndarray, t_count: int, lo: np.ndarray, hi: np.ndarray,
                base: np.ndarray, offset: float, l_alpha: float, l_beta: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joints q (K, T, 2) deg and arms elbow, tip (K, T, 2) mm of one positioner's
    K candidate motions at steps 0..T-1: from q0 (2,) deg, piece kind[k, s] (-1:
    none) of delta (P, 2) deg starting at step start[k, s], advanced as its path
    parameter samples (P, L) (held at its last sample after L), each joint
    clipped to [lo, hi]; then the forward kinematics of a positioner at base (2,)
    mm with its alpha offset (deg) and arm lengths (mm). The same operations in
    the same order as the numpy expressions of :func:`planner.schedule.trajectories`
    and :func:`planner.geometry.forward_kinematics`, so the same values."""
    n_k, n_s, length = kind.shape[0], kind.shape[1], samples.shape[1]
    q = np.empty((n_k, t_count, 2))
    elbow = np.empty((n_k, t_count, 2))
    tip = np.empty((n_k, t_count, 2))
    for k in range(n_k):
        for t in range(t_count):
            qa, qb = q0[0], q0[1]
            for s in range(n_s):
                p = kind[k, s]
                if p < 0:
                    continue
                idx = t - start[k, s]
                if idx < 0:
                    v = 0.0
                else:
                    v = samples[p, min(idx, length - 1)]
                qa += v * delta[p, 0]
                qb += v * delta[p, 1]
            qa = min(max(qa, lo[0]), hi[0])
            qb = min(max(qb, lo[1]), hi[1])
            q[k, t, 0], q[k, t, 1] = qa, qb
            if t > 0 and qa == q[k, t - 1, 0] and qb == q[k, t - 1, 1]:   # at rest
                elbow[k, t, 0], elbow[k, t, 1] = elbow[k, t - 1, 0], elbow[k, t - 1, 1]
                tip[k, t, 0], tip[k, t, 1] = tip[k, t - 1, 0], tip[k, t - 1, 1]
                continue
            elbow[k, t, 0], elbow[k, t, 1], tip[k, t, 0], tip[k, t, 1] = arm_xy(
                base[0], base[1], offset, l_alpha, l_beta, qa, qb)
    return q, elbow, tip


@numba.njit(cache=True, nogil=True)
def bounded_distances(elbow: np.ndarray, tip: np.ndarray, i: np.ndarray, j: np.ndarray,
                      cutoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beta-arm distances (H, P) mm of pairs (i[p], j[p]) at each of H samples
    (elbow, tip (H, N, 2) mm): exact where the midpoint bound is below cutoff[p]
    (``exact``), else that bound, at least 0 (see
    :func:`planner.geometry.pair_distance_bounded`, whose numpy expressions these
    are, in the same order)."""
    n_h, n_p = elbow.shape[0], len(i)
    dist = np.empty((n_h, n_p))
    exact = np.empty((n_h, n_p), dtype=np.bool_)
    for h in range(n_h):
        for p in range(n_p):
            a, b = i[p], j[p]
            eax, eay, tax, tay = elbow[h, a, 0], elbow[h, a, 1], tip[h, a, 0], tip[h, a, 1]
            ebx, eby, tbx, tby = elbow[h, b, 0], elbow[h, b, 1], tip[h, b, 0], tip[h, b, 1]
            half_a = 0.5 * math.hypot(tax - eax, tay - eay)
            half_b = 0.5 * math.hypot(tbx - ebx, tby - eby)
            gx = 0.5 * (eax + tax) - 0.5 * (ebx + tbx)
            gy = 0.5 * (eay + tay) - 0.5 * (eby + tby)
            bound = math.hypot(gx, gy) - half_a - half_b
            if bound < cutoff[p]:
                exact[h, p] = True
                dist[h, p] = segment_distance_xy(eax, eay, tax, tay, ebx, eby, tbx, tby)
            else:
                exact[h, p] = False
                dist[h, p] = max(bound, 0.0)
    return dist, exact


@numba.njit(cache=True, inline="always")
def _pose_at(t: np.ndarray, q: np.ndarray, k: int, hi: int, tau: float) -> tuple[float, float]:
    """Joints (deg) at time tau of the knots t, q from row k (the last at or
    before tau, or the first) to hi: linear between knots, held outside them."""
    if k + 1 >= hi or tau <= t[k]:
        return q[k, 0], q[k, 1]
    f = (tau - t[k]) / (t[k + 1] - t[k])
    return q[k, 0] + f * (q[k + 1, 0] - q[k, 0]), q[k, 1] + f * (q[k + 1, 1] - q[k, 1])


@numba.njit(cache=True, inline="always")
def _next_knot(t: np.ndarray, k: int, hi: int, tau: float) -> float:
    """The first knot time after tau of the knots from row k (see
    :func:`_pose_at`) to hi (inf: none)."""
    if t[k] > tau:
        return t[k]
    return t[k + 1] if k + 1 < hi else np.inf


@numba.njit(cache=True, inline="always")
def _sweep_clearance(geo: np.ndarray, i: int, j: int, fid: np.ndarray, f: int,
                     ai: float, bi: float, aj: float, bj: float) -> float:
    """Capsule clearance (mm) of positioner row i at (ai, bi) deg against row j
    at (aj, bj) deg, or (j < 0) against fiducial row f."""
    eix, eiy, tix, tiy = arm_xy(geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], ai, bi)
    if j < 0:
        return point_segment_xy(fid[f, 0], fid[f, 1], eix, eiy, tix, tiy) - geo[i, 5] - fid[f, 2]
    ejx, ejy, tjx, tjy = arm_xy(geo[j, 0], geo[j, 1], geo[j, 2], geo[j, 3], geo[j, 4], aj, bj)
    return segment_distance_xy(eix, eiy, tix, tiy, ejx, ejy, tjx, tjy) - geo[i, 5] - geo[j, 5]


@numba.njit(cache=True, nogil=True)
def sweep_pairs(t: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                geo: np.ndarray, pairs: np.ndarray, fid: np.ndarray, max_step: float,
                out: np.ndarray, samples: np.ndarray) -> None:
    """The clearance check of :mod:`planner.verify`, pair by pair. Positioner row
    r's knots are t[lo[r]:hi[r]] s (increasing), q[lo[r]:hi[r]] (., 2) deg; geo
    (N, 6): base x, y (mm), alpha offset (deg), l_alpha, l_beta, buffer (mm).
    ``pairs`` (P, 2): rows [i, j], or with ``fid`` (F, 3: x, y, radius mm) not
    empty, [i, fiducial row]. Each pair is sampled at its own knot times (the
    union of its members'; between them both move linearly), and an interval
    whose clearance the conservative bound (ends c0, c1 >= 0, c0 + c1 < what
    the arms move, ``(l_alpha + l_beta) |d alpha| + l_beta |d beta|`` in rad)
    does not keep is sampled inside so that no joint moves more than
    ``max_step`` deg. Writes out (P, 5): lowest clearance seen, time and
    clearance of the first sample in collision, start time and lowest
    clearance of the first interval in collision between clear ends (nan where
    none); samples (P,): the samples evaluated."""
    fiducial = fid.shape[0] > 0
    for p in range(pairs.shape[0]):
        i = pairs[p, 0]
        j = -1 if fiducial else pairs[p, 1]
        f = pairs[p, 1] if fiducial else 0
        ki, hi_i = lo[i], hi[i]
        kj, hi_j = (lo[j], hi[j]) if j >= 0 else (0, 0)
        tau = t[ki] if j < 0 else min(t[ki], t[kj])
        lowest, hit_t, hit_c, dip_t, dip_c = np.inf, np.nan, np.nan, np.nan, np.nan
        count = 0
        prev_c, pai, pbi, paj, pbj, prev_t = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        first = True
        while True:
            while ki + 1 < hi_i and t[ki + 1] <= tau:
                ki += 1
            ai, bi = _pose_at(t, q, ki, hi_i, tau)
            aj, bj = 0.0, 0.0
            if j >= 0:
                while kj + 1 < hi_j and t[kj + 1] <= tau:
                    kj += 1
                aj, bj = _pose_at(t, q, kj, hi_j, tau)
            if not first and ai == pai and bi == pbi and aj == paj and bj == pbj:
                c = prev_c                               # neither moved
            else:
                c = _sweep_clearance(geo, i, j, fid, f, ai, bi, aj, bj)
                count += 1
                if not first and prev_c >= 0.0 and c >= 0.0:
                    da, db = abs(ai - pai), abs(bi - pbi)
                    move = ((geo[i, 3] + geo[i, 4]) * da + geo[i, 4] * db) * _DEG
                    step = max(da, db)
                    if j >= 0:
                        ea, eb = abs(aj - paj), abs(bj - pbj)
                        move += ((geo[j, 3] + geo[j, 4]) * ea + geo[j, 4] * eb) * _DEG
                        step = max(step, max(ea, eb))
                    if prev_c + c < move:
                        n = max(1, int(math.ceil(step / max_step - 1e-9)))
                        dip = np.inf
                        for s in range(1, n):
                            g = s / n
                            d = _sweep_clearance(geo, i, j, fid, f, pai + g * (ai - pai),
                                                 pbi + g * (bi - pbi), paj + g * (aj - paj),
                                                 pbj + g * (bj - pbj))
                            dip = min(dip, d)
                        count += n - 1
                        lowest = min(lowest, dip)
                        if dip < 0.0 and np.isnan(dip_t):
                            dip_t, dip_c = prev_t, dip
            if c < 0.0 and np.isnan(hit_t):
                hit_t, hit_c = tau, c
            lowest = min(lowest, c)
            first = False
            prev_c, pai, pbi, paj, pbj, prev_t = c, ai, bi, aj, bj, tau
            nxt = _next_knot(t, ki, hi_i, tau)
            if j >= 0:
                nxt = min(nxt, _next_knot(t, kj, hi_j, tau))
            if nxt == np.inf:
                break
            tau = nxt
        out[p, 0], out[p, 1], out[p, 2], out[p, 3], out[p, 4] = lowest, hit_t, hit_c, dip_t, dip_c
        samples[p] = count


#: Veltkamp's splitting factor for doubles (2^27 + 1).
_SPLIT = 134217729.0


@numba.njit(cache=True, inline="always")
def _two_product(a: float, b: float) -> tuple[float, float]:
    """p, e with p = fl(a b) and p + e = a b exactly (Dekker)."""
    p = a * b
    c = _SPLIT * a
    ah = c - (c - a)
    al = a - ah
    c = _SPLIT * b
    bh = c - (c - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@numba.njit(cache=True)
def _write_int(out: np.ndarray, at: int, k: int, width: int) -> int:
    """Digits of k >= 0 at out[at:], at least ``width`` of them (zero-padded)."""
    n = 0
    tmp = k
    while True:
        n += 1
        tmp //= 10
        if tmp == 0:
            break
    n = max(n, width)
    for i in range(n - 1, -1, -1):
        out[at + i] = 48 + k % 10
        k //= 10
    return at + n


@numba.njit(cache=True)
def _write_fixed(out: np.ndarray, at: int, x: float, decimals: int, scale: float,
                 unit: int) -> int:
    """x with ``decimals`` decimals, rounded to nearest (ties to even) on its
    exact value, as C's ``%.<decimals>f`` (a sign on negative values and -0)."""
    if x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0):
        out[at] = 45
        at += 1
    p, e = _two_product(abs(x), scale)      # |x| 10^decimals = p + e exactly
    k = np.rint(p)
    ei = np.rint(e)                         # non-zero only where p >= 2^53 (p whole)
    whole = int(k) + int(ei)                # (integers: above 2^53 doubles skip some)
    d, f = p - k, e - ei                    # both exact, in [-0.5, 0.5]
    # The part that may be a half, and what breaks the tie: where p is halfway,
    # f (half an ulp of p at most: 0.05 is a little over 0.05, so 0.5 rounds up
    # though 0.5 + f == 0.5); else f alone (d is 0 where |f| can be a half).
    half, rest = (d, f) if d != 0.0 else (f, 0.0)
    if half == 0.5 and (rest > 0.0 or (rest == 0.0 and whole % 2 == 1)):
        whole += 1
    elif half == -0.5 and (rest < 0.0 or (rest == 0.0 and whole % 2 == 1)):
        whole -= 1
    at = _write_int(out, at, whole // unit, 1)
    if decimals > 0:
        out[at] = 46
        at = _write_int(out, at + 1, whole % unit, decimals)
    return at


@numba.njit(cache=True)
def format_rows(ids: np.ndarray, values: np.ndarray, decimals: int, out: np.ndarray) -> int:
    """Rows ``id,v_0,...,v_m`` (ids (R,) int64, values (R, m) float64, each value
    as ``%.<decimals>f``), one per line, into out (uint8, at least
    (22 + m (20 + decimals)) R bytes for values below 1e18); returns the bytes
    written. (|values| 10^decimals must stay below 2^63.)"""
    scale = 10.0 ** decimals
    unit = 10 ** decimals
    at = 0
    for r in range(len(ids)):
        k = ids[r]
        if k < 0:
            out[at] = 45
            at += 1
            k = -k
        at = _write_int(out, at, k, 1)
        for j in range(values.shape[1]):
            out[at] = 44
            at = _write_fixed(out, at + 1, values[r, j], decimals, scale, unit)
        out[at] = 10
        at += 1
    return at


def compiled_cache_present() -> bool:
    """Whether numba's on-disk cache of the package's kernels exists (index files in a
    ``__pycache__`` folder of the package, or in numba's own cache folder): without
    it, the first plan of a new install compiles the kernels first."""
    from pathlib import Path

    package = Path(__file__).resolve().parent
    if any(package.rglob("__pycache__/*.nbi")):
        return True
    cache_dir = getattr(numba.config, "CACHE_DIR", "")
    return bool(cache_dir) and any(Path(cache_dir).rglob("*.nbi"))
