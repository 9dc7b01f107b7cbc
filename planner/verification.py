"""Independent verification of a command table, as the motors would run it.

Checks, with the named tolerances of :class:`VerifySettings`, using only the
scenario and the table (nothing from the optimiser):

- every positioner of the scenario has knots, and no unknown one does;
- the first knot is at t = 0 and equals the start pose; all last knots share the
  same time (the makespan); every knot of a disabled positioner is its start pose;
- joint ranges at every knot (linear interpolation stays inside a box);
- segment velocities ``|dq/dt| <= vmax`` and knot accelerations (the spec's
  finite differences) ``<= amax`` per joint;
- capsule clearance between every neighbour pair and against fiducials along the
  linearly interpolated motion, each pair at its own knot times (the union of
  its two positioners': between them both move linearly), by a *conservative
  continuous* check: over an interval where the joints move by (d alpha, d
  beta), no point of a beta arm moves more than
  ``delta = ((l_alpha + l_beta) |d alpha| + l_beta |d beta|) pi/180``, so a pair's
  clearance there is at least ``(c0 + c1 - delta_i - delta_j) / 2``. Intervals
  where that bound is negative (with both ends clear) are sampled so that no
  joint moves more than ``max_step_deg`` between samples (the spec's sampled
  check);
- targets reached: the last knot puts the tip within ``target_tol_mm``.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .io.export import CommandTable
from .io.jaeger import TIME_STEP_S, snap_times
from .model.errors import PlannerError, SettingsError
from .model.geometry import forward_kinematics, kernel_arms, kernel_fiducials
from .model.kernels import sweep_pairs
from .model.neighbours import neighbour_graph
from .model.scenario import Scenario

KINDS = ("missing", "unknown", "start", "disabled", "timing", "range", "velocity", "acceleration",
         "collision", "fiducial_collision")


@dataclass(frozen=True)
class VerifySettings:
    """Tolerances: start_tol_deg for the first knot; time_tol_s for the common
    end time; limit_rel_tol relative slack on velocity and acceleration limits
    (for the 6 decimals of the file); max_step_deg joint motion between clearance
    samples; target_tol_mm (the spec's 0.01 mm); threads: parts of the pairs whose
    clearances are checked at once (the same result with any number)."""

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
    samples; makespan_s; samples: clearance samples evaluated (pair poses)."""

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
    for i in np.flatnonzero(scenario.positioners.disabled):
        t_i, q_i = table.knots(int(col[i]))
        moved = np.abs(q_i - scenario.start[i]).max(axis=1)
        if moved.max() > st.start_tol_deg:
            k = int(np.argmax(moved > st.start_tol_deg))
            v.append(Violation("disabled", int(ids[i]), float(t_i[k]), float(moved[k]),
                               st.start_tol_deg, "a disabled positioner moves"))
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


def _check_clearance(scenario: Scenario, table: CommandTable, col: np.ndarray,
                     st: VerifySettings, v: list[Violation]) -> tuple[float, int]:
    """Every neighbour pair (and positioner-fiducial pair) checked along the
    motion at its own knot times (:func:`planner.kernels.sweep_pairs`); one
    violation per pair and kind of finding (at a sample, between clear ones):
    its first. The lowest clearance seen and the samples evaluated."""
    pos, fid = scenario.positioners, scenario.fiducials
    graph = neighbour_graph(pos, fid)
    geo = kernel_arms(pos)
    fid_geo = kernel_fiducials(fid.xy, fid.radius)
    min_clear, samples = np.inf, 0
    ids = pos.ids
    for kind, pairs, other in (("collision", graph.pairs, np.zeros((0, 3))),
                               ("fiducial_collision", graph.fiducial_pairs, fid_geo)):
        if not len(pairs):
            continue
        out, count = _sweep(table, col, geo, pairs, other, st)
        min_clear = min(min_clear, float(out[:, 0].min()))
        samples += int(count.sum())
        where = "capsules overlap" if kind == "collision" else "arm overlaps the fiducial"
        for at, value, detail in ((1, 2, "at a knot"), (3, 4, "between knots")):
            for p in np.flatnonzero(~np.isnan(out[:, at])):
                i, j = pairs[p]
                v.append(Violation(kind, int(ids[i]), float(out[p, at]), float(out[p, value]),
                                   0.0, f"{where} {detail}",
                                   other=int(ids[j]) if kind == "collision" else int(j)))
    return float(min_clear), samples


def _sweep(table: CommandTable, col: np.ndarray, geo: np.ndarray, pairs: np.ndarray,
           fid: np.ndarray, st: VerifySettings) -> tuple[np.ndarray, np.ndarray]:
    """:func:`planner.kernels.sweep_pairs` of ``pairs`` (P, 2) in ``st.threads``
    parts side by side (the kernel releases the GIL; the same result with any
    number): its (P, 5) findings and (P,) sample counts."""
    t = np.ascontiguousarray(table.t_s, dtype=float)
    q = np.ascontiguousarray(table.q_deg, dtype=float)
    lo = np.ascontiguousarray(table.offsets[col], dtype=np.int64)
    hi = np.ascontiguousarray(table.offsets[col + 1], dtype=np.int64)
    pairs = np.ascontiguousarray(pairs, dtype=np.int64)
    out = np.empty((len(pairs), 5))
    count = np.zeros(len(pairs), dtype=np.int64)
    cuts = np.linspace(0, len(pairs), min(st.threads, len(pairs)) + 1).astype(np.int64)

    def part(k: int) -> None:
        a, b = cuts[k], cuts[k + 1]
        sweep_pairs(t, q, lo, hi, geo, pairs[a:b], fid, st.max_step_deg, out[a:b], count[a:b])
    with ThreadPoolExecutor(len(cuts) - 1) as pool:
        list(pool.map(part, range(len(cuts) - 1)))
    return out, count


class SnapRefused(PlannerError):
    """No stretch of ``table``'s times put on jaeger's grid verifies. Fields:
    ``violations`` (of the last try)."""

    def __init__(self, violations: tuple[Violation, ...]) -> None:
        self.violations = violations
        v = violations[0]
        super().__init__(f"the table on jaeger's {TIME_STEP_S * 1e3:g} ms time grid fails "
                         f"verification ({len(violations)} violations, first: {v.kind} "
                         f"positioner {v.positioner} at t={v.t_s:.4f} s: {v.detail})")


#: Time stretches tried, in order, when a table snapped to jaeger's grid breaks a
#: limit (a stretch of every time slows every motion, collision-free as before).
SNAP_STRETCHES = (1.0, 1.0005, 1.001, 1.002, 1.005, 1.01, 1.02, 1.05)


def for_jaeger(scenario: Scenario, table: CommandTable,
               settings: VerifySettings | None = None) -> CommandTable:
    """``table`` with its times on jaeger's 0.5 ms grid (:func:`snap_times`), verified
    against ``scenario``; stretched by the first of :data:`SNAP_STRETCHES` that
    verifies, else :class:`SnapRefused`."""
    result = None
    for stretch in SNAP_STRETCHES:
        snapped = snap_times(CommandTable(table.ids, table.offsets, table.t_s * stretch,
                                          table.q_deg))
        result = verify(scenario, snapped, settings)
        if result.ok:
            return snapped
    assert result is not None
    raise SnapRefused(result.violations)
