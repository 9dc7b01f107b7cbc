"""Independent verification of a command table, as the motors would run it.

Checks, with the named tolerances of :class:`VerifySettings`, using only the
scenario and the table (nothing from the optimiser):

- every positioner of the scenario has knots, and no unknown one does;
- the first knot is at t = 0 and equals the start pose; all last knots share the
  same time (the makespan);
- joint ranges at every knot (linear interpolation stays inside a box);
- segment velocities ``|dq/dt| <= vmax`` and knot accelerations (the spec's
  finite differences) ``<= amax`` per joint;
- capsule clearance between every neighbour pair and against fiducials along the
  linearly interpolated motion, by a *conservative continuous* check: over an
  interval where the joints move by (d alpha, d beta), no point of a beta arm
  moves more than ``delta = ((l_alpha + l_beta) |d alpha| + l_beta |d beta|) pi/180``,
  so a pair's clearance there is at least ``(c0 + c1 - delta_i - delta_j) / 2``.
  Intervals where that bound is negative (with both ends clear) are sampled so
  that no joint moves more than ``max_step_deg`` between samples (the spec's
  sampled check), every such interval of the table at once;
- targets reached: the last knot puts the tip within ``target_tol_mm``.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .errors import SettingsError
from .export import CommandTable
from .geometry import (DEG, arms_at, fiducial_clearance, forward_kinematics, pair_clearance,
                       point_segment_distance, segment_distance)
from .neighbours import neighbour_graph
from .scenario import Scenario

KINDS = ("missing", "unknown", "start", "timing", "range", "velocity", "acceleration",
         "collision", "fiducial_collision")


@dataclass(frozen=True)
class VerifySettings:
    """Tolerances: start_tol_deg for the first knot; time_tol_s for the common
    end time; limit_rel_tol relative slack on velocity and acceleration limits
    (for the 6 decimals of the file); max_step_deg joint motion between clearance
    samples; target_tol_mm (the spec's 0.01 mm); threads: chunks of samples whose
    clearances are found at once (the same result with any number)."""

    start_tol_deg: float = 1e-5
    time_tol_s: float = 1e-6
    limit_rel_tol: float = 1e-6
    range_tol_deg: float = 1e-6
    max_step_deg: float = 0.2
    target_tol_mm: float = 0.01
    threads: int = 2

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise SettingsError("verify threads", self.threads, "must be >= 1")


@dataclass(frozen=True)
class Violation:
    """kind (one of :data:`KINDS`), positioner id (the first of a pair), other (the
    second positioner or the fiducial index, else None), t_s, value, limit, detail."""

    kind: str
    positioner: int
    t_s: float
    value: float
    limit: float
    detail: str
    other: int | None = None

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, "positioner": self.positioner, "other": self.other,
                "t_s": round(self.t_s, 6), "value": round(self.value, 6),
                "limit": round(self.limit, 6), "detail": self.detail}


@dataclass(frozen=True)
class VerifyResult:
    """ok: no violation. reached (N,) bool per scenario positioner (targets
    within tolerance; True without target); min_clearance_mm over all pairs and
    samples; makespan_s; samples: clearance samples evaluated."""

    violations: tuple[Violation, ...]
    reached: np.ndarray
    targeted: np.ndarray
    min_clearance_mm: float
    makespan_s: float
    samples: int
    wall_time_s: float

    @property
    def ok(self) -> bool:
        return not self.violations

    def to_json(self, limit: int = 100) -> dict[str, object]:
        return {"ok": self.ok, "violations": len(self.violations),
                "first_violations": [v.to_json() for v in self.violations[:limit]],
                "targets": int(self.targeted.sum()),
                "reached": int((self.reached & self.targeted).sum()),
                "min_clearance_mm": round(self.min_clearance_mm, 6),
                "makespan_s": round(self.makespan_s, 6), "clearance_samples": self.samples,
                "wall_time_s": round(self.wall_time_s, 6)}


def verify(scenario: Scenario, table: CommandTable,
           settings: VerifySettings | None = None) -> VerifyResult:
    """Verify ``table`` against ``scenario``."""
    t0 = time.perf_counter()
    st = settings or VerifySettings()
    pos = scenario.positioners
    v: list[Violation] = []
    col = _match_ids(scenario, table, v)
    targeted = np.zeros(scenario.n, dtype=bool)
    targeted[scenario.targets.index] = True
    if v:
        return VerifyResult(tuple(v), np.zeros(scenario.n, bool), targeted, -np.inf, np.nan, 0,
                            time.perf_counter() - t0)
    makespan = _check_timing(scenario, table, col, st, v)
    _check_limits(scenario, table, col, st, v)
    min_clear, samples = _check_clearance(scenario, table, col, st, v)
    last = table.q_deg[table.offsets[col + 1] - 1]
    _, tip = forward_kinematics(pos, last)
    reached = np.ones(scenario.n, dtype=bool)
    err = np.linalg.norm(tip[scenario.targets.index] - scenario.targets.xy, axis=1)
    reached[scenario.targets.index] = err <= st.target_tol_mm
    v.sort(key=lambda x: (KINDS.index(x.kind), x.t_s, x.positioner))
    return VerifyResult(tuple(v), reached, targeted, min_clear, makespan, samples,
                        time.perf_counter() - t0)


def _match_ids(scenario: Scenario, table: CommandTable, v: list[Violation]) -> np.ndarray:
    """col[i]: the table row block of scenario positioner i."""
    where = {int(pid): k for k, pid in enumerate(table.ids)}
    col = np.array([where.get(int(pid), -1) for pid in scenario.positioners.ids])
    for i in np.flatnonzero(col < 0):
        pid = int(scenario.positioners.ids[i])
        v.append(Violation("missing", pid, 0.0, 0, 0, "no knots for this positioner"))
    known = set(int(p) for p in scenario.positioners.ids)
    for pid in table.ids:
        if int(pid) not in known:
            v.append(Violation("unknown", int(pid), 0.0, 0, 0, "not a positioner of the scenario"))
    return col


def _check_timing(scenario: Scenario, table: CommandTable, col: np.ndarray,
                  st: VerifySettings, v: list[Violation]) -> float:
    ids = scenario.positioners.ids
    first, last = table.offsets[col], table.offsets[col + 1] - 1
    t_first, t_last = table.t_s[first], table.t_s[last]
    dq = np.abs(table.q_deg[first] - scenario.start).max(axis=1)
    for i in np.flatnonzero((np.abs(t_first) > st.time_tol_s) | (dq > st.start_tol_deg)):
        v.append(Violation("start", int(ids[i]), float(t_first[i]), float(dq[i]),
                           st.start_tol_deg, "first knot is not the start pose at t = 0"))
    makespan = float(t_last.max())
    for i in np.flatnonzero(t_last < makespan - st.time_tol_s):
        v.append(Violation("timing", int(ids[i]), float(t_last[i]), float(t_last[i]), makespan,
                           "last knot ends before the makespan"))
    return makespan


def _check_limits(scenario: Scenario, table: CommandTable, col: np.ndarray,
                  st: VerifySettings, v: list[Violation]) -> None:
    pos = scenario.positioners
    owner = np.repeat(np.arange(scenario.n), table.knot_counts[col])
    rows = np.concatenate([np.arange(table.offsets[c], table.offsets[c + 1]) for c in col])
    t, q = table.t_s[rows], table.q_deg[rows]
    rng = pos.joint_range[owner]
    out = (q < rng[:, :, 0] - st.range_tol_deg) | (q > rng[:, :, 1] + st.range_tol_deg)
    for k in np.flatnonzero(out.any(axis=1))[:1000]:
        j = int(np.argmax(out[k]))
        v.append(Violation("range", int(pos.ids[owner[k]]), float(t[k]), float(q[k, j]),
                           float(rng[k, j, 1] if q[k, j] > rng[k, j, 1] else rng[k, j, 0]),
                           f"{'alpha' if j == 0 else 'beta'} outside its range"))
    same = owner[1:] == owner[:-1]
    dt = np.diff(t)
    vel = np.diff(q, axis=0) / np.where(same, dt, 1.0)[:, None]
    vmax = pos.vmax[owner[:-1]] * (1 + st.limit_rel_tol)
    bad = same[:, None] & (np.abs(vel) > vmax)
    for k in np.flatnonzero(bad.any(axis=1))[:1000]:
        j = int(np.argmax(bad[k]))
        v.append(Violation("velocity", int(pos.ids[owner[k]]), float(t[k]), float(vel[k, j]),
                           float(pos.vmax[owner[k], j]),
                           f"{'alpha' if j == 0 else 'beta'} segment velocity deg/s"))
    both = same[1:] & same[:-1]
    acc = (vel[1:] - vel[:-1]) / np.where(both, (t[2:] - t[:-2]) / 2, 1.0)[:, None]
    amax = pos.amax[owner[1:-1]] * (1 + st.limit_rel_tol)
    bad = both[:, None] & (np.abs(acc) > amax)
    for k in np.flatnonzero(bad.any(axis=1))[:1000]:
        j = int(np.argmax(bad[k]))
        v.append(Violation("acceleration", int(pos.ids[owner[k + 1]]), float(t[k + 1]),
                           float(acc[k, j]), float(pos.amax[owner[k + 1], j]),
                           f"{'alpha' if j == 0 else 'beta'} knot acceleration deg/s^2"))


#: Samples whose clearances are held at once (a retimed table of a large field
#: samples thousands of times: 26,000 positioners' 200,000 pairs at 3,500 samples
#: would take 5.6 GB in one array).
CLEARANCE_CHUNK = 256


def _check_clearance(scenario: Scenario, table: CommandTable, col: np.ndarray,
                     st: VerifySettings, v: list[Violation]) -> tuple[float, int]:
    pos, fid = scenario.positioners, scenario.fiducials
    graph = neighbour_graph(pos, fid)
    times = np.unique(np.concatenate([table.knots(c)[0] for c in col]))
    q = table.sample(times, col)
    # Radius of motion (mm/deg) per joint: how far an arm point moves per degree.
    reach = np.stack([pos.l_alpha + pos.l_beta, pos.l_beta], axis=1) * DEG
    min_clear = np.inf
    samples = len(times)
    for kind, pairs in (("collision", graph.pairs), ("fiducial_collision", graph.fiducial_pairs)):
        if not len(pairs):
            continue
        seen: set[int] = set()
        between: list[Violation] = []
        for t0, t1, clear, delta in _chunks(scenario, q, reach, pairs, kind, st.threads):
            min_clear = min(min_clear, float(clear.min()))
            first = 0 if t0 == 0 else 1
            _report_samples(scenario, clear[first:], times[t0 + first:t1], pairs, kind, v,
                            seen)
            # Intervals whose conservative bound is negative, with both ends clear.
            a, b = clear[:-1], clear[1:]
            todo = np.argwhere((a >= 0) & (b >= 0) & (a + b < delta))  # (interval, pair)
            for c in range(0, len(todo), BETWEEN_CHUNK):
                k, p = todo[c:c + BETWEEN_CHUNK].T
                lowest, more = _between(scenario, q, t0 + k, pairs[p], kind, st)
                samples += more
                for r in np.flatnonzero(lowest < 0):
                    min_clear = min(min_clear, float(lowest[r]))
                    i, j = pairs[p[r]]
                    between.append(Violation(
                        kind, int(pos.ids[i]), float(times[t0 + k[r]]), float(lowest[r]), 0.0,
                        "capsules overlap between knots" if kind == "collision"
                        else "arm overlaps the fiducial between knots",
                        other=int(pos.ids[j]) if kind == "collision" else int(j)))
        v.extend(between)
    return float(min_clear), samples


def _chunks(scenario: Scenario, q: np.ndarray, reach: np.ndarray, pairs: np.ndarray,
            kind: str, threads: int):
    """For each chunk of the samples q (T, N, 2) deg (CLEARANCE_CHUNK over
    ``threads`` samples), in order: its first and end sample (t0, t1;
    neighbouring chunks share one), the clearances (t1 - t0, P) mm of ``pairs``
    and the bound (t1 - t0 - 1, P) mm on how much they drop over each interval.
    ``threads`` (>= 1) chunks at a time, side by side (the distance kernel
    releases the GIL; at most that many chunks held)."""
    size = max(1, CLEARANCE_CHUNK // threads)   # as much memory as one chunk
    spans = [(t0, min(len(q), t0 + size + 1)) for t0 in range(0, max(len(q) - 1, 1), size)]

    def one(span: tuple[int, int]) -> tuple[int, int, np.ndarray, np.ndarray]:
        t0, t1 = span
        return (t0, t1, _clearance(scenario, q[t0:t1], pairs, kind),
                _delta(q[t0:t1 - 1], q[t0 + 1:t1], reach, pairs, kind))
    with ThreadPoolExecutor(threads) as pool:
        for w in range(0, len(spans), threads):
            yield from pool.map(one, spans[w:w + threads])


def _clearance(scenario: Scenario, q: np.ndarray, pairs: np.ndarray, kind: str) -> np.ndarray:
    pos, fid = scenario.positioners, scenario.fiducials
    out = np.empty((len(q), len(pairs)))
    for k0 in range(0, len(q), 64):  # chunks of samples bound memory
        elbow, tip = forward_kinematics(pos, q[k0:k0 + 64])
        if kind == "collision":  # exact below 1 mm: plenty for the interval bound
            out[k0:k0 + elbow.shape[0]] = pair_clearance(pos, elbow, tip, pairs,
                                                         exact_below=1.0)
        else:
            out[k0:k0 + elbow.shape[0]] = fiducial_clearance(pos, elbow, tip, fid.xy,
                                                             fid.radius, pairs)
    return out


def _delta(q0: np.ndarray, q1: np.ndarray, reach: np.ndarray, pairs: np.ndarray,
           kind: str) -> np.ndarray:
    """(T-1, P) bound on how much a pair's clearance can drop over each interval."""
    move = np.einsum("tnj,nj->tn", np.abs(q1 - q0), reach)           # mm per positioner
    if kind == "collision":
        return move[:, pairs[:, 0]] + move[:, pairs[:, 1]]
    return move[:, pairs[:, 0]]


def _report_samples(scenario: Scenario, clear: np.ndarray, times: np.ndarray, pairs: np.ndarray,
                    kind: str, v: list[Violation], seen: set[int]) -> None:
    """A violation for each pair colliding at a sample, its first (pairs in
    ``seen`` are not reported again; those reported are added)."""
    ids = scenario.positioners.ids
    hit_t, hit_p = np.nonzero(clear < 0)
    for k, p in zip(hit_t, hit_p, strict=True):
        if p in seen:  # one violation per pair: its first
            continue
        seen.add(int(p))
        i, j = pairs[p]
        v.append(Violation(kind, int(ids[i]), float(times[k]), float(clear[k, p]), 0.0,
                           "capsules overlap at a knot" if kind == "collision"
                           else "arm overlaps the fiducial at a knot",
                           other=int(ids[j]) if kind == "collision" else int(j)))


#: Intervals of pairs looked at at once between their knots, and samples inside
#: them evaluated at once (memory: a coarse table, e.g. two knots a positioner,
#: has every pair's interval sampled, up to 1,800 samples each).
BETWEEN_CHUNK = 20000
BETWEEN_SAMPLES = 400_000


def _between(scenario: Scenario, q: np.ndarray, k: np.ndarray, pairs: np.ndarray,
             kind: str, st: VerifySettings) -> tuple[np.ndarray, int]:
    """The lowest clearance (M,) mm inside M intervals (from sample k (M,) of the
    poses q (T, N, 2) deg to k + 1: the motion is linear between them) of
    ``pairs`` (M, 2) (positioner rows, or [row, fiducial]): sampled so that no
    joint moves more than ``max_step_deg`` between samples (the spec's check;
    their ends, clear, are the caller's). Also the samples evaluated."""
    m = 2 if kind == "collision" else 1
    rows = pairs[:, :m]                                             # (M, m)
    a0, a1 = q[k[:, None], rows], q[k[:, None] + 1, rows]           # (M, m, 2)
    step = np.abs(a1 - a0).max(axis=(1, 2), initial=0.0)
    n = np.maximum(1, np.ceil(step / st.max_step_deg - 1e-9)).astype(np.int64)
    lowest = np.full(len(pairs), np.inf)
    # Groups of intervals of at most BETWEEN_SAMPLES interior samples (or one).
    group = np.cumsum(n - 1) // BETWEEN_SAMPLES
    cuts = np.flatnonzero(np.diff(group)) + 1
    for part in np.split(np.arange(len(pairs)), cuts):
        lowest[part] = _sampled(scenario, a0[part], a1[part], n[part], pairs[part], kind)
    return lowest, int((n - 1).sum())


def _sampled(scenario: Scenario, a0: np.ndarray, a1: np.ndarray, n: np.ndarray,
             pairs: np.ndarray, kind: str) -> np.ndarray:
    """The lowest clearance (M,) mm at the n - 1 interior samples of each interval,
    from the members' poses a0 to a1 (M, m, 2) deg (inf where there are none)."""
    pos, fid = scenario.positioners, scenario.fiducials
    rows = pairs[:, :a0.shape[1]]
    item = np.repeat(np.arange(len(pairs)), n - 1)                  # interior samples
    first = np.repeat(np.cumsum(n - 1) - (n - 1), n - 1)
    frac = (np.arange(len(item)) - first + 1) / n[item]
    qs = a0[item] + frac[:, None, None] * (a1 - a0)[item]           # (S, m, 2)
    r = rows[item]
    elbow, tip = arms_at(qs, pos.base[r], pos.alpha_offset[r], pos.l_alpha[r], pos.l_beta[r])
    if kind == "collision":
        d = (segment_distance(elbow[:, 0], tip[:, 0], elbow[:, 1], tip[:, 1])
             - pos.buffer[r[:, 0]] - pos.buffer[r[:, 1]])
    else:
        f = pairs[item, 1]
        d = (point_segment_distance(fid.xy[f], elbow[:, 0], tip[:, 0]) - pos.buffer[r[:, 0]]
             - fid.radius[f])
    lowest = np.full(len(pairs), np.inf)
    np.minimum.at(lowest, item, d)
    return lowest
