"""Completeness seeking (paper Sec. 5.2): change lambda3, then the assignment,
until the completeness equation predicts that every neighbourhood is complete.

1. **lambda3** is searched on a grid over [0, ``lambda3_max_fraction`` x lambda1]:
   the value predicting the fewest incomplete neighbourhoods wins (ties: the one
   closest to the scenario's). As the derivation shows, lambda3 can only shrink a
   predicted displacement, never remove it.
2. **Assignment changes** for the neighbourhoods still predicted incomplete, each
   kept only if it lowers the number of incomplete neighbourhoods around it and
   keeps every end pose collision-free: flipping a target's inverse-kinematics
   branch (where the joint ranges allow both), and swapping the targets of two
   members of the neighbourhood that can each reach the other's. Targets (with
   their priorities) move between positioners; none is ever dropped.

Candidates are re-predicted on a local region (the changed positioners and every
positioner within two steps of the neighbour graph), so seeking stays cheap on
large fields; the final scenario is predicted again as a whole.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from ..model.errors import SettingsError
from ..model.geometry import inverse_kinematics
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import FieldParameters, Scenario, Targets
from ..potential.apf import FieldSettings
from .check import CheckResult, check
from .completeness import DEFAULT_TOLERANCE_MM, CompletenessResult, predict


@dataclass(frozen=True)
class SeekSettings:
    """lambda3 grid over [0, lambda3_max_fraction x lambda1] with lambda3_steps
    values; tolerance_mm of the prediction; max_passes over the assignment."""

    lambda3_max_fraction: float = 0.5
    lambda3_steps: int = 11
    tolerance_mm: float = DEFAULT_TOLERANCE_MM
    max_passes: int = 2

    def __post_init__(self) -> None:
        if not self.lambda3_max_fraction >= 0:
            raise SettingsError("lambda3_max_fraction", self.lambda3_max_fraction, "must be >= 0")
        if self.lambda3_steps < 1 or self.max_passes < 0:
            raise SettingsError("lambda3_steps", self.lambda3_steps, "must be >= 1")


@dataclass(frozen=True)
class Change:
    """One change: kind 'lambda3', 'branch' or 'swap'; positioner ids; why."""

    kind: str
    positioners: tuple[int, ...]
    reason: str

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, "positioners": list(self.positioners), "reason": self.reason}


@dataclass(frozen=True)
class SeekResult:
    scenario: Scenario
    field_settings: FieldSettings
    changes: tuple[Change, ...]
    before: CompletenessResult
    after: CompletenessResult

    @property
    def complete(self) -> bool:
        return self.after.complete

    def to_json(self) -> dict[str, object]:
        return {"format": "fiberpos-seek/1", "scenario": self.scenario.name,
                "complete_predicted": self.complete,
                "incomplete_before": len(self.before.incomplete),
                "incomplete_after": len(self.after.incomplete),
                "lambda3": self.field_settings.lambda3,
                "changes": [c.to_json() for c in self.changes],
                "unresolved": [h.to_json() for h in self.after.incomplete]}


def seek(scenario: Scenario, field_settings: FieldSettings | None = None,
         settings: SeekSettings | None = None) -> SeekResult:
    """Seek a scenario predicted complete. Raises :class:`SettingsError` if the
    assignment is infeasible to begin with (run ``planner check``)."""
    settings = settings or SeekSettings()
    fs = field_settings or FieldSettings.from_parameters(scenario.parameters)
    graph = neighbour_graph(scenario.positioners, scenario.fiducials)
    checked = check(scenario, graph)
    if not checked.feasible:
        raise SettingsError("scenario", scenario.name, "the assignment is infeasible "
                            f"({len(checked.problems)} problems); run 'planner check'")
    before = predict(scenario, fs, settings.tolerance_mm, checked, graph)
    changes: list[Change] = []
    fs = _seek_lambda3(scenario, fs, settings, before, changes, checked, graph)
    current = _freeze_poses(scenario, checked.end_pose)
    explicit = ~np.isnan(scenario.targets.pose[:, 0])
    for _ in range(settings.max_passes):
        result = predict(current, fs, settings.tolerance_mm, graph=graph)
        if result.complete:
            break
        current, explicit, changed = _assignment_pass(current, explicit, fs, settings, graph,
                                                      result, changes)
        if not changed:
            break
    out = _thaw_poses(current, explicit)
    params = FieldParameters(lambda1=fs.lambda1, lambda2=fs.lambda2, lambda3=fs.lambda3,
                             D=fs.D, d=fs.d)
    out = replace(out, parameters=params)
    after = predict(out, fs, settings.tolerance_mm)
    return SeekResult(out, fs, tuple(changes), before, after)


def _seek_lambda3(scenario: Scenario, fs: FieldSettings, settings: SeekSettings,
                  before: CompletenessResult, changes: list[Change], checked: CheckResult,
                  graph: NeighbourGraph) -> FieldSettings:
    if fs.field != "capf" or before.complete:
        return fs
    grid = np.linspace(0.0, settings.lambda3_max_fraction * fs.lambda1, settings.lambda3_steps)
    best, best_key = fs, (len(before.incomplete), 0.0)
    for lam3 in grid:
        trial = replace(fs, lambda3=float(lam3))
        n_bad = len(predict(scenario, trial, settings.tolerance_mm, checked, graph).incomplete)
        key = (n_bad, abs(lam3 - fs.lambda3))
        if key < best_key:
            best, best_key = trial, key
    if best.lambda3 != fs.lambda3:
        changes.append(Change("lambda3", (), f"lambda3 {fs.lambda3:g} -> {best.lambda3:g}: "
                              f"incomplete neighbourhoods {len(before.incomplete)} -> "
                              f"{best_key[0]}"))
    return best


def _freeze_poses(scenario: Scenario, end_pose: np.ndarray) -> Scenario:
    t = scenario.targets
    return replace(scenario, targets=replace(t, pose=end_pose[t.index].copy()))


def _thaw_poses(scenario: Scenario, explicit: np.ndarray) -> Scenario:
    t = scenario.targets
    pose = np.where(explicit[:, None], t.pose, np.nan)
    return replace(scenario, targets=replace(t, pose=pose))


def _region(graph: NeighbourGraph, rows: np.ndarray, hops: int) -> np.ndarray:
    region = set(int(r) for r in rows)
    frontier = set(region)
    for _ in range(hops):
        frontier = {int(k) for r in frontier for k in graph.neighbours(r)} - region
        region |= frontier
    return np.array(sorted(region))


def _local_score(scenario: Scenario, fs: FieldSettings, settings: SeekSettings,
                 graph: NeighbourGraph, rows: np.ndarray) -> int | None:
    """Incomplete neighbourhoods whose centre is a changed row or adjacent to one,
    predicted on the local region; None if an end pose there collides."""
    region = _region(graph, rows, 2)
    sub = scenario.subset(region)
    if not check(sub).feasible:
        return None
    ids = scenario.positioners.ids
    watched = {int(ids[r]) for r in _region(graph, rows, 1)}
    result = predict(sub, fs, settings.tolerance_mm)
    return sum(1 for h in result.incomplete if h.centre in watched)


def _assignment_pass(scenario: Scenario, explicit: np.ndarray, fs: FieldSettings,
                     settings: SeekSettings, graph: NeighbourGraph, result: CompletenessResult,
                     changes: list[Change]) -> tuple[Scenario, np.ndarray, bool]:
    """Try the candidates of each incomplete neighbourhood; keep the first that
    lowers the local count of incomplete neighbourhoods."""
    pos = scenario.positioners
    row_of = {int(pid): i for i, pid in enumerate(pos.ids)}
    repelling = set(int(r) for r in result.system.active.ravel())
    changed = False
    for hood in result.incomplete:
        members = [row_of[m] for m in hood.members]
        trow = scenario.target_row()
        culprits = np.array([r for r in members if r in repelling and trow[r] >= 0], int)
        if not culprits.size:
            continue
        baseline: dict[tuple[int, ...], int | None] = {}
        for cand, new_explicit, (kind, listed, text) in _candidates(scenario, explicit,
                                                                     culprits, graph):
            rows = np.array(listed)
            after = _local_score(cand, fs, settings, graph, rows)
            if after is None:
                continue
            key = tuple(int(r) for r in rows)
            if key not in baseline:
                baseline[key] = _local_score(scenario, fs, settings, graph, rows)
            before = baseline[key]
            if before is not None and after < before:
                ids = tuple(int(pos.ids[r]) for r in rows)
                changes.append(Change(kind, ids, text.format(ids=ids, before=before,
                                                             after=after)))
                scenario, explicit, changed = cand, new_explicit, True
                break
    return scenario, explicit, changed


def _candidates(scenario: Scenario, explicit: np.ndarray, rows: np.ndarray,
                graph: NeighbourGraph
                ) -> Iterator[tuple[Scenario, np.ndarray, tuple[str, list[int], str]]]:
    """Branch flips of ``rows`` (targeted rows repelling at their targets), then
    swaps of their targets with those of the positioners their arms can touch."""
    pos, t = scenario.positioners, scenario.targets
    trow = scenario.target_row()
    for r in rows:
        k = trow[r]
        ik = inverse_kinematics(pos.subset(np.array([r])), t.xy[k:k + 1],
                                near=scenario.start[r:r + 1])
        if not ik.allowed[0].all():
            continue
        current = 1 if np.sin(np.radians(t.pose[k, 1])) < 0 else 0
        pose = t.pose.copy()
        pose[k] = ik.q[0, 1 - current]
        ex = explicit.copy()
        ex[k] = True
        yield (replace(scenario, targets=replace(t, pose=pose)), ex,
               ("branch", [r], "flipped the inverse-kinematics branch of positioner {ids[0]}: "
                "incomplete neighbourhoods around it {before} -> {after}"))
    tried: set[tuple[int, int]] = set()
    for a in rows:
        for b in graph.neighbours(int(a)):
            pair = (int(min(a, b)), int(max(a, b)))
            if trow[b] < 0 or pair in tried:
                continue
            tried.add(pair)
            ka, kb = trow[a], trow[b]
            sub = pos.subset(np.array([a, b]))
            ik = inverse_kinematics(sub, t.xy[[kb, ka]], near=scenario.start[[a, b]])
            if not ik.reachable.all():
                continue
            pick = np.argmax(ik.allowed, axis=1)
            xy, prio, pose = t.xy.copy(), t.priority.copy(), t.pose.copy()
            xy[[ka, kb]] = t.xy[[kb, ka]]
            prio[[ka, kb]] = t.priority[[kb, ka]]
            pose[[ka, kb]] = ik.q[np.arange(2), pick]
            ex = explicit.copy()
            ex[[ka, kb]] = False
            yield (replace(scenario, targets=Targets(t.index, xy, prio, pose)), ex,
                   ("swap", [a, b], "swapped the targets of positioners {ids[0]} and {ids[1]}: "
                    "incomplete neighbourhoods around them {before} -> {after}"))

