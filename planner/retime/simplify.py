"""Knot budgets: fewer knots per positioner, the same motion within a tolerance.

Controllers limit how many points a trajectory holds (MOONS waveforms: 128
steps; SDSS-V downsamples to about 0.2 deg). :func:`simplify` removes knots
from each positioner of a verified table, greedily and top-down
(Ramer-Douglas-Peucker with a priority queue): it starts from the first and
last knots and keeps adding the original knot that the simplified motion misses
most, until every knot is within ``tolerance_deg`` or the positioner holds
``max_knots``. Both motions are linear between knots, so their largest
difference is at an original knot: the deviation reported is exact.

The simplified table is verified again (:mod:`planner.verify`). Where a
positioner is in a violation, its tolerance is divided by ``tighten`` and it is
simplified again from the original; a velocity or acceleration violation of a
positioner already at its knot budget stretches the whole table in time by
``stretch`` (every positioner alike, so the coordination is kept), which is
what changes the makespan. A table that still fails after ``rounds`` rounds is
returned with ``ok`` False and must not be written.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from ..io.export import CommandTable
from ..model.errors import SettingsError
from ..model.scenario import Scenario
from ..verification import VerifyResult, VerifySettings, verify

#: Deviation (deg) below which a knot is never kept: the table's 6 decimals.
EXACT_DEG = 1e-6


@dataclass(frozen=True)
class SimplifySettings:
    """max_knots: the most knots a positioner may hold (>= 2), or None; tolerance_deg:
    the largest joint deviation from the original motion, deg, or None (then only
    knots within EXACT_DEG are dropped, down to max_knots); rounds: verify/repair
    rounds at most; tighten: the tolerance divisor of a positioner in a violation,
    per repair round; stretch: the time stretch per repair round when a positioner
    at its budget breaks a limit."""

    max_knots: int | None = None
    tolerance_deg: float | None = None
    rounds: int = 8
    tighten: float = 4.0
    stretch: float = 1.05

    def __post_init__(self) -> None:
        if self.max_knots is not None and self.max_knots < 2:
            raise SettingsError("max_knots", self.max_knots, "must be at least 2")
        if self.tolerance_deg is not None and not self.tolerance_deg > 0:
            raise SettingsError("tolerance_deg", self.tolerance_deg, "must be > 0")
        if self.rounds < 1:
            raise SettingsError("rounds", self.rounds, "must be at least 1")

    @property
    def active(self) -> bool:
        return self.max_knots is not None or self.tolerance_deg is not None


@dataclass(frozen=True)
class SimplifyResult:
    """table: the simplified table (write it only when ok); verification of it;
    knots_before / knots_after: totals; max_knots_after: the most any positioner
    holds; max_deviation_deg from the original motion (time-stretched when
    stretch > 1); makespans before and after, s; rounds used."""

    ok: bool
    table: CommandTable
    verification: VerifyResult
    knots_before: int
    knots_after: int
    max_knots_after: int
    max_deviation_deg: float
    stretch: float
    makespan_before_s: float
    makespan_after_s: float
    rounds: int
    detail: str

    def to_json(self, settings: SimplifySettings) -> dict[str, object]:
        return {"ok": self.ok, "max_knots": settings.max_knots,
                "tolerance_deg": settings.tolerance_deg,
                "knots_before": self.knots_before, "knots_after": self.knots_after,
                "max_knots_per_positioner": self.max_knots_after,
                "max_deviation_deg": round(self.max_deviation_deg, 9),
                "time_stretch": round(self.stretch, 6),
                "makespan_before_s": round(self.makespan_before_s, 6),
                "makespan_after_s": round(self.makespan_after_s, 6),
                "makespan_change_s": round(self.makespan_after_s - self.makespan_before_s, 6),
                "rounds": self.rounds, "detail": self.detail}


def simplify_knots(t: np.ndarray, q: np.ndarray, tolerance_deg: float,
                   max_knots: int | None) -> tuple[np.ndarray, float]:
    """Indices (sorted) of the knots of one positioner (times t (m,) s, angles
    q (m, 2) deg) to keep, and the largest deviation (deg) of the kept motion."""
    m = len(t)
    budget = m if max_knots is None else min(max_knots, m)
    if m <= 2:
        return np.arange(m), 0.0
    keep = [0, m - 1]
    heap: list[tuple[float, int, int, int]] = []  # (-deviation, worst knot, a, b)

    def push(a: int, b: int) -> None:
        if b - a < 2:
            return
        w = (t[a + 1:b] - t[a]) / (t[b] - t[a])
        line = q[a] + w[:, None] * (q[b] - q[a])
        dev = np.abs(q[a + 1:b] - line).max(axis=1)
        k = int(np.argmax(dev))
        heapq.heappush(heap, (-float(dev[k]), a + 1 + k, a, b))

    push(0, m - 1)
    floor = max(tolerance_deg, EXACT_DEG)
    while heap and len(keep) < budget and -heap[0][0] > floor:
        _, k, a, b = heapq.heappop(heap)
        keep.append(k)
        push(a, k)
        push(k, b)
    worst = -heap[0][0] if heap else 0.0
    return np.array(sorted(keep)), max(worst, 0.0)


def build_simplified(table: CommandTable, tolerance_deg: np.ndarray,
                     max_knots: int | None) -> tuple[CommandTable, np.ndarray]:
    """The table with each positioner k simplified to ``tolerance_deg[k]``; and the
    deviation (deg) per positioner."""
    rows, offsets, dev = [], [0], np.zeros(table.n)
    for k in range(table.n):
        tk, qk = table.knots(k)
        idx, dev[k] = simplify_knots(tk, qk, float(tolerance_deg[k]), max_knots)
        rows.append(table.offsets[k] + idx)
        offsets.append(offsets[-1] + len(idx))
    sel = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    return (CommandTable(table.ids, np.asarray(offsets, dtype=np.int64), table.t_s[sel],
                         table.q_deg[sel]), dev)


def simplify(scenario: Scenario, table: CommandTable, settings: SimplifySettings,
             verify_settings: VerifySettings | None = None) -> SimplifyResult:
    """Simplify a verified ``table`` within ``settings``, verify, repair; see the
    module docstring."""
    if not settings.active:
        raise ValueError("simplify: neither max_knots nor tolerance_deg is set")
    tol = np.full(table.n, settings.tolerance_deg or 0.0)
    stretch, before = 1.0, table.makespan_s
    for rounds in range(1, settings.rounds + 1):  # noqa: B007 (reported after the loop)
        source = table if stretch == 1.0 else CommandTable(table.ids, table.offsets,
                                                           table.t_s * stretch, table.q_deg)
        out, dev = build_simplified(source, tol, settings.max_knots)
        out = out.as_written()          # a stretch moves the times off the file's decimals
        result = verify(scenario, out, verify_settings)
        if result.ok:
            break
        involved = np.unique(table.rows_of(np.array(
            [v.positioner for v in result.violations]
            + [v.other for v in result.violations if v.kind == "collision"], dtype=np.int64)))
        tol[involved] = np.where(tol[involved] > 0, tol[involved], dev[involved]) / settings.tighten
        limited = table.rows_of(np.array([v.positioner for v in result.violations
                                          if v.kind in ("velocity", "acceleration")],
                                         dtype=np.int64))
        if settings.max_knots is not None and (out.knot_counts[limited]
                                               >= settings.max_knots).any():
            stretch *= settings.stretch
    counts = out.knot_counts
    detail = ("verified" if result.ok else
              f"{len(result.violations)} violations left after {rounds} rounds "
              f"(first: {result.violations[0].kind} of positioner "
              f"{result.violations[0].positioner})")
    return SimplifyResult(result.ok, out, result, int(table.knot_counts.sum()),
                          int(counts.sum()), int(counts.max(initial=0)),
                          float(dev.max(initial=0.0)), stretch, before, out.makespan_s,
                          rounds, detail)
