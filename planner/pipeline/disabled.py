"""Planning around disabled positioners.

A disabled positioner cannot move: it holds its start pose for the whole plan, as an
obstacle. The strategies plan the positioners that can move, in a scenario where each
disabled arm is a row of fixed discs covering its capsule (``capsule_cover``: every
point of the capsule inside a disc, no disc more than ``PlanSettings.stuck_cover_mm``
wider), so everything the planner does around fiducials (end-pose checks, searches,
refinements, the verifier) keeps clear of the stuck arms. The plan of the movable part
gets the disabled positioners back as rows that hold their start pose, and the whole
table is verified against the real scenario, capsules and all.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..feasibility.check import check
from ..feasibility.static_reach import static_capsules
from ..io.export import CommandTable
from ..model.geometry import capsule_cover, forward_kinematics, segment_distance
from ..model.scenario import Fiducials, Scenario, Targets
from ..verification import verify
from .result import Attempt, PlanResult, PlanStatus, Unreached, UnreachedReason
from .settings import PlanSettings


@dataclass(frozen=True)
class MovablePart:
    """The positioners that can move: ``scenario`` (their rows, the targets they may
    still reach, the fiducials and the discs covering the disabled arms) and ``rows``
    (E,), their rows in the whole scenario; ``unreached``: the targets lost to a
    disabled positioner (on it, or with an end pose over a stuck arm); ``end_pose``
    (N, 2) deg: the whole scenario's checked end poses."""

    scenario: Scenario
    rows: np.ndarray
    unreached: tuple[Unreached, ...]
    end_pose: np.ndarray


def movable_part(scenario: Scenario, cover_mm: float) -> MovablePart:
    """The part of ``scenario`` that can move (see :class:`MovablePart`)."""
    pos = scenario.positioners
    checked = check(scenario)
    lost = [Unreached(p.positioner, UnreachedReason.DISABLED, p.detail)
            for p in checked.problems if p.kind == "disabled"]
    lost_ids = np.array([u.positioner for u in lost], dtype=np.int64)
    rows = np.flatnonzero(~pos.disabled)
    off = np.flatnonzero(pos.disabled)
    elbow, tip = forward_kinematics(pos.subset(off), scenario.start[off])
    xy, radius, _ = capsule_cover(elbow, tip, pos.buffer[off], cover_mm)
    fid = scenario.fiducials
    fiducials = Fiducials(np.concatenate([fid.xy, xy]), np.concatenate([fid.radius, radius]))
    t = scenario.targets
    keep = ~np.isin(pos.ids[t.index], lost_ids)
    targets = Targets(t.index[keep], t.xy[keep], t.priority[keep], t.pose[keep])
    whole = replace(scenario, targets=targets, fiducials=fiducials)
    return MovablePart(whole.subset(rows), rows, tuple(sorted(lost, key=lambda u: u.positioner)),
                       checked.end_pose)


def with_disabled(scenario: Scenario, table: CommandTable) -> CommandTable:
    """``table`` (the movable part's) with every disabled positioner of ``scenario``
    holding its start pose from t = 0 to the makespan, in id order."""
    pos = scenario.positioners
    end = table.makespan_s
    times = np.array([0.0, end]) if end > 0 else np.array([0.0])
    blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {
        int(pid): table.knots(k) for k, pid in enumerate(table.ids)}
    for i in np.flatnonzero(pos.disabled):
        blocks[int(pos.ids[i])] = times, np.tile(scenario.start[i], (len(times), 1))
    ids = np.array(sorted(blocks), dtype=np.int64)
    counts = np.array([len(blocks[int(pid)][0]) for pid in ids], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    t_s = np.concatenate([blocks[int(pid)][0] for pid in ids])
    q = np.concatenate([blocks[int(pid)][1] for pid in ids])
    return CommandTable(ids, offsets, t_s, q)


def plan_around_disabled(scenario: Scenario, settings: PlanSettings,
                         plan_movable: Callable[[Scenario], PlanResult]) -> PlanResult:
    """Plan ``scenario``, whose disabled positioners hold their start poses, with
    ``plan_movable`` on its movable part; the whole table verified again."""
    t0 = time.perf_counter()
    part = movable_part(scenario, settings.stuck_cover_mm)
    if not len(part.rows):
        return _all_disabled(scenario, settings, part, t0)
    inner = plan_movable(part.scenario)
    unreached = tuple(sorted(part.unreached + _relabelled(scenario, part.end_pose,
                                                          inner.unreached,
                                                          settings.stuck_cover_mm),
                             key=lambda u: u.positioner))
    timings = dict(inner.timings_s)
    common = dict(unreached=unreached, targets=scenario.targets.m, timings_s=timings)
    if inner.table is None:
        timings["total"] = time.perf_counter() - t0
        return replace(inner, **common)  # type: ignore[arg-type]
    table = with_disabled(scenario, inner.table)
    ts = time.perf_counter()
    ver = verify(scenario, table, settings.verify)
    timings["verify_with_disabled"] = time.perf_counter() - ts
    timings["total"] = time.perf_counter() - t0
    attempt = Attempt("with-disabled", ver.ok, ver.makespan_s,
                      f"{int(scenario.positioners.disabled.sum())} disabled positioners "
                      f"added, holding their start poses; whole table verified",
                      timings["verify_with_disabled"])
    attempts = inner.attempts + (attempt,)
    if not ver.ok:
        return replace(inner, status=PlanStatus.NO_PLAN, table=None, verification=None,
                       strategy=None, attempts=attempts, **common)  # type: ignore[arg-type]
    status = PlanStatus.COMPLETE if not unreached else PlanStatus.INCOMPLETE
    return replace(inner, status=status, table=table, verification=ver, attempts=attempts,
                   **common)  # type: ignore[arg-type]


def _relabelled(scenario: Scenario, end: np.ndarray, unreached: tuple[Unreached, ...],
                cover_mm: float) -> tuple[Unreached, ...]:
    """The movable part's ``unreached``, where an end pose (of ``end`` (N, 2) deg, the
    whole scenario's checked ones) was lost only to the discs around a disabled arm
    (clear of the arm itself by less than ``cover_mm``) says so."""
    pos = scenario.positioners
    a, b, radius, owner = static_capsules(scenario)
    arm = owner >= 0
    row = {int(pid): i for i, pid in enumerate(pos.ids)}
    out = []
    for u in unreached:
        i = row[u.positioner]
        if u.reason is UnreachedReason.END_COLLISION and arm.any():
            elbow, tip = forward_kinematics(pos.subset(np.array([i])), end[i][None])
            clear = segment_distance(elbow, tip, a[arm], b[arm]) - radius[arm] - pos.buffer[i]
            k = int(np.argmin(clear))
            if 0.0 <= clear[k] < cover_mm:
                u = Unreached(u.positioner, UnreachedReason.DISABLED,
                              f"its end pose passes {clear[k]:.4f} mm from disabled positioner "
                              f"{int(pos.ids[owner[arm][k]])}'s arm, inside the "
                              f"{cover_mm:g} mm kept around disabled arms")
        out.append(u)
    return tuple(out)


def _all_disabled(scenario: Scenario, settings: PlanSettings, part: MovablePart,
                  t0: float) -> PlanResult:
    """The plan of a field where nothing can move: every positioner holds its start."""
    empty = CommandTable(np.empty(0, dtype=np.int64), np.zeros(1, dtype=np.int64),
                         np.empty(0), np.empty((0, 2)))
    table = with_disabled(scenario, empty)
    ver = verify(scenario, table, settings.verify)
    wall = time.perf_counter() - t0
    attempt = Attempt("with-disabled", ver.ok, ver.makespan_s,
                      "every positioner is disabled and holds its start pose", wall)
    status = (PlanStatus.NO_PLAN if not ver.ok else
              PlanStatus.INCOMPLETE if part.unreached else PlanStatus.COMPLETE)
    ok = ver.ok
    return PlanResult(status, table if ok else None, ver if ok else None,
                      "with-disabled" if ok else None, part.unreached, scenario.targets.m,
                      0.0, (attempt,), {"total": wall}, settings)
