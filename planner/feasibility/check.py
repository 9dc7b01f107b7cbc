"""Feasibility of a target assignment, before any motion is planned.

``check(scenario)`` answers: are the start poses collision-free, is every target
reachable within the joint ranges, and do the end poses (targets, plus the start
pose of every positioner without a target) collide with each other or with a
fiducial? Can it get there at all around the fiducials and disabled arms? A disabled
positioner holds its start pose: a target on it is ``disabled``, and so is a target
whose end pose overlaps a disabled arm or that no path reaches around one. Where both
inverse-kinematics branches are allowed it chooses branches so that end poses do not
collide where possible.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..model.geometry import (
    RANGE_TOL_DEG,
    fiducial_clearance,
    forward_kinematics,
    inverse_kinematics,
    pair_clearance,
    point_segment_distance,
    segment_distance,
)
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Positioners, Scenario
from .static_reach import static_capsules, statically_blocked

#: Problem kinds, in the order they are reported.
KINDS = ("start_collision", "unreachable", "disabled", "end_collision", "fiducial_collision")
#: Sweeps of the end-pose branch search.
BRANCH_SWEEPS = 4


@dataclass(frozen=True)
class Problem:
    """One reason the assignment cannot be executed. ``positioner`` is an id;
    ``phase`` which poses it concerns: "start", "end" or "target" (reachability)."""

    positioner: int
    kind: str
    detail: str
    phase: str = "end"

    def to_json(self) -> dict[str, object]:
        return {"positioner": self.positioner, "kind": self.kind, "detail": self.detail}


@dataclass(frozen=True)
class CheckResult:
    """Outcome of :func:`check`.

    end_pose (N, 2) deg: the chosen end pose (start pose where a positioner has no
    target, its target is unreachable, or its end pose hits a fiducial); branch (N,)
    IK branch used (-1: none, 0 or 1 as in :class:`~planner.geometry.IKSolution`);
    reachable (N,) bool,
    True for positioners without target; problems sorted by kind then id.
    """

    name: str
    n_positioners: int
    n_targets: int
    end_pose: np.ndarray
    branch: np.ndarray
    reachable: np.ndarray
    problems: tuple[Problem, ...]
    wall_time_s: float

    @property
    def feasible(self) -> bool:
        return not self.problems

    def problem_ids(self, kind: str) -> set[int]:
        return {p.positioner for p in self.problems if p.kind == kind}

    def to_json(self) -> dict[str, object]:
        return {"scenario": self.name, "feasible": self.feasible,
                "positioners": self.n_positioners, "targets": self.n_targets,
                "problems": [p.to_json() for p in self.problems],
                "wall_time_s": round(self.wall_time_s, 6)}


def check(scenario: Scenario, graph: NeighbourGraph | None = None) -> CheckResult:
    """Check start poses, reachability and end poses of ``scenario``."""
    t0 = time.perf_counter()
    pos, fid = scenario.positioners, scenario.fiducials
    graph = graph or neighbour_graph(pos, fid)
    problems = _pose_problems(scenario, graph, scenario.start, "start")
    problems = [p if p.kind != "end_collision" else
                Problem(p.positioner, "start_collision", p.detail, p.phase) for p in problems]
    end, branch, reachable, unreachable = _end_poses(scenario)
    problems += unreachable
    # Unreachable targets are already reported; their end pose is the start pose.
    end, branch = _choose_branches(scenario, graph, end, branch)
    problems += _cut_off(scenario, end, branch, reachable)
    end_problems = _pose_problems(scenario, graph, end, "end")
    home = {p.positioner for p in end_problems if p.kind == "fiducial_collision"}
    if home:
        # An arm whose end pose hits a fiducial stays at its start: its neighbours'
        # branches are chosen, and their end poses checked, against that.
        rows = np.flatnonzero(np.isin(scenario.positioners.ids, list(home)))
        end, branch = end.copy(), branch.copy()
        end[rows], branch[rows] = scenario.start[rows], -1
        end, branch = _choose_branches(scenario, graph, end, branch)
        end_problems = [p for p in end_problems if p.kind == "fiducial_collision"] + [
            p for p in _pose_problems(scenario, graph, end, "end")
            if p.kind != "fiducial_collision" and p.positioner not in home]
    problems += end_problems
    order = {k: n for n, k in enumerate(KINDS)}
    problems.sort(key=lambda p: (order[p.kind], p.positioner))
    return CheckResult(name=scenario.name, n_positioners=scenario.n,
                       n_targets=scenario.targets.m, end_pose=end, branch=branch,
                       reachable=reachable, problems=tuple(problems),
                       wall_time_s=time.perf_counter() - t0)


def _end_poses(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Problem]]:
    """Initial end poses and branches; problems for unreachable targets."""
    pos, t = scenario.positioners, scenario.targets
    end = scenario.start.copy()
    branch = np.full(scenario.n, -1, dtype=np.int64)
    reachable = np.ones(scenario.n, dtype=bool)
    problems: list[Problem] = []
    if t.m == 0:
        return end, branch, reachable, problems
    sub = pos.subset(t.index)
    ik = inverse_kinematics(sub, t.xy, near=scenario.start[t.index])
    given = ~np.isnan(t.pose[:, 0])
    in_range = _in_range(sub, t.pose)
    # Default branch: the allowed one closest in joint space to the start pose.
    cost = np.abs(ik.q - scenario.start[t.index][:, None, :]).sum(axis=2)
    cost = np.where(ik.allowed, cost, np.inf)
    pick = np.argmin(cost, axis=1)
    ok = np.where(given, in_range, ik.reachable)
    off = pos.disabled[t.index]
    for k in np.flatnonzero(off):
        row = int(t.index[k])
        reachable[row] = False
        problems.append(Problem(int(pos.ids[row]), "disabled",
                                "the positioner is disabled: it holds its start pose", "target"))
    ok &= ~off
    for k in np.flatnonzero(~ok & ~off):
        row = int(t.index[k])
        reachable[row] = False
        problems.append(Problem(int(pos.ids[row]), "unreachable",
                                _unreachable_detail(scenario, int(k), given[k], ik.in_annulus[k]),
                                "target"))
    rows = t.index[ok]
    end[rows] = np.where(given[ok, None], t.pose[ok], ik.q[ok, pick[ok]])
    branch[rows] = np.where(given[ok], _branch_of(t.pose[ok]), pick[ok])
    return end, branch, reachable, problems


def _cut_off(scenario: Scenario, end: np.ndarray, branch: np.ndarray,
             reachable: np.ndarray) -> list[Problem]:
    """Problems for the targets that no path reaches around the fiducials and disabled
    arms (:func:`statically_blocked`), on either allowed branch; a target reached only
    on its other branch moves there. ``end``, ``branch`` and ``reachable`` are updated."""
    pos, t = scenario.positioners, scenario.targets
    caps = static_capsules(scenario)
    if not len(caps[2]) or t.m == 0:
        return []
    ik = inverse_kinematics(pos.subset(t.index), t.xy, near=scenario.start[t.index])
    problems: list[Problem] = []
    for k, row in enumerate(t.index):
        if not reachable[row] or not statically_blocked(scenario, int(row), end[row], caps):
            continue
        other = 1 - int(branch[row])
        if (np.isnan(t.pose[k, 0]) and ik.allowed[k, other]
                and not statically_blocked(scenario, int(row), ik.q[k, other], caps)):
            end[row], branch[row] = ik.q[k, other], other
            continue
        stuck = sorted(int(pos.ids[o]) for o in set(caps[3][caps[3] >= 0]) if
                       np.linalg.norm(pos.base[o] - pos.base[row]) < pos.reach[o] + pos.reach[row]
                       + pos.buffer[o] + pos.buffer[row])
        names = ([f"disabled positioner{'s' if len(stuck) > 1 else ''} "
                  f"{', '.join(map(str, stuck))}"] if stuck else []) + \
            (["fiducials"] if scenario.fiducials.f else [])
        kind, around = "disabled" if stuck else "unreachable", " and ".join(names)
        problems.append(Problem(int(pos.ids[row]), kind, f"no path from its start pose to "
                                f"the target around the {around}: they cut its joint space "
                                f"(branches tried: {_branches_tried(ik.allowed[k], t.pose[k])})",
                                "target"))
        reachable[row] = False
        end[row], branch[row] = scenario.start[row], -1
    return problems


def _branches_tried(allowed: np.ndarray, pose: np.ndarray) -> str:
    if not np.isnan(pose[0]):
        return "the given pose"
    return " and ".join(str(b) for b in (0, 1) if allowed[b])


def _branch_of(q: np.ndarray) -> np.ndarray:
    return (np.sin(np.radians(q[:, 1])) < 0).astype(np.int64)


def _in_range(pos: Positioners, q: np.ndarray) -> np.ndarray:
    rng = pos.joint_range
    return np.all((q >= rng[:, :, 0] - RANGE_TOL_DEG) & (q <= rng[:, :, 1] + RANGE_TOL_DEG),
                  axis=1)


def _unreachable_detail(scenario: Scenario, k: int, given: bool, in_annulus: bool) -> str:
    pos, t = scenario.positioners, scenario.targets
    row = t.index[k]
    rng = f"alpha_range [{pos.alpha_range[row, 0]:g}, {pos.alpha_range[row, 1]:g}], " \
          f"beta_range [{pos.beta_range[row, 0]:g}, {pos.beta_range[row, 1]:g}]"
    if given:
        return (f"target pose ({t.pose[k, 0]:g}, {t.pose[k, 1]:g}) deg is outside the "
                f"joint ranges ({rng})")
    r = float(np.linalg.norm(t.xy[k] - pos.base[row]))
    lo = abs(pos.l_alpha[row] - pos.l_beta[row])
    hi = pos.l_alpha[row] + pos.l_beta[row]
    if not in_annulus:
        return (f"target ({t.xy[k, 0]:.3f}, {t.xy[k, 1]:.3f}) mm is {r:.3f} mm from the base; "
                f"the tip reaches [{lo:.3f}, {hi:.3f}] mm")
    return f"no inverse-kinematics branch fits the joint ranges ({rng})"


def _choose_branches(scenario: Scenario, graph: NeighbourGraph, end: np.ndarray,
                     branch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local search over the branches of positioners with two allowed ones: each in
    conflict flips alone where that lowers its conflicts; a pair of neighbours in
    conflict tries its four combinations together (two branches can each clash with
    the other's current one while another pairing is clear)."""
    pos, t = scenario.positioners, scenario.targets
    if t.m == 0:
        return end, branch
    sub = pos.subset(t.index)
    ik = inverse_kinematics(sub, t.xy, near=scenario.start[t.index])
    flexible = np.zeros(scenario.n, dtype=bool)
    flexible[t.index] = ik.allowed.all(axis=1) & np.isnan(t.pose[:, 0]) & (branch[t.index] >= 0)
    if not flexible.any():
        return end, branch
    options = np.full((scenario.n, 2, 2), np.nan)
    options[t.index] = ik.q
    end = end.copy()
    branch = branch.copy()
    for _ in range(BRANCH_SWEEPS):
        elbow, tip = forward_kinematics(pos, end)
        clear = pair_clearance(pos, elbow, tip, graph.pairs)
        hit = graph.pairs[clear < 0].ravel()
        if graph.fiducial_pairs.size:
            fc = fiducial_clearance(pos, elbow, tip, scenario.fiducials.xy,
                                    scenario.fiducials.radius, graph.fiducial_pairs)
            hit = np.concatenate([hit, graph.fiducial_pairs[fc < 0, 0]])
        todo = np.unique(hit[flexible[hit]])
        changed = False
        for i in todo:
            counts = [_conflicts(scenario, graph, end, i, options[i, b]) for b in (0, 1)]
            best = int(np.argmin(counts))
            if best != branch[i] and counts[best] < counts[branch[i]]:
                branch[i], end[i] = best, options[i, best]
                changed = True
        for i, j in graph.pairs[clear < 0]:
            if flexible[i] and flexible[j]:
                changed |= _flip_pair(scenario, graph, end, branch, options, int(i), int(j))
        if not changed:
            break
    return end, branch


def _flip_pair(scenario: Scenario, graph: NeighbourGraph, end: np.ndarray, branch: np.ndarray,
               options: np.ndarray, i: int, j: int) -> bool:
    """Rows i and j on the combination of their branches with the fewest conflicts
    (both counted, each against the other's branch in the combination), where that
    is fewer than now; whether they changed."""
    def total(bi: int, bj: int) -> int:
        trial = end.copy()
        trial[i], trial[j] = options[i, bi], options[j, bj]
        return (_conflicts(scenario, graph, trial, i, trial[i])
                + _conflicts(scenario, graph, trial, j, trial[j]))
    now = (int(branch[i]), int(branch[j]))
    scores = {(bi, bj): total(bi, bj) for bi in (0, 1) for bj in (0, 1)}
    best = min(scores, key=lambda k: (scores[k], k != now))
    if scores[best] >= scores[now]:
        return False
    (branch[i], branch[j]), end[i], end[j] = best, options[i, best[0]], options[j, best[1]]
    return True


def _conflicts(scenario: Scenario, graph: NeighbourGraph, end: np.ndarray, i: int,
               qi: np.ndarray) -> int:
    """How many neighbours and fiducials positioner row ``i`` hits at pose ``qi``."""
    pos = scenario.positioners
    one = pos.subset(np.array([i]))
    e_i, t_i = forward_kinematics(one, qi[None, :])
    nb = graph.neighbours(i)
    e_n, t_n = forward_kinematics(pos.subset(nb), end[nb])
    d = segment_distance(e_i, t_i, e_n, t_n) - pos.buffer[i] - pos.buffer[nb]
    count = int((d < 0).sum())
    fp = graph.fiducial_pairs[graph.fiducial_pairs[:, 0] == i, 1]
    if fp.size:
        fid = scenario.fiducials
        df = point_segment_distance(fid.xy[fp], e_i, t_i) - pos.buffer[i] - fid.radius[fp]
        count += int((df < 0).sum())
    return count


def _pose_problems(scenario: Scenario, graph: NeighbourGraph, q: np.ndarray,
                   phase: str) -> list[Problem]:
    """Collisions among the ``phase`` ("start" or "end") poses ``q`` (N, 2) deg:
    ``end_collision`` between positioners (callers rename for start poses),
    ``fiducial_collision``, and, among end poses, ``disabled`` for an arm that overlaps
    a disabled one (whose end pose is its start, already checked)."""
    pos, fid = scenario.positioners, scenario.fiducials
    ids, off = pos.ids, pos.disabled if phase == "end" else np.zeros(pos.n, dtype=bool)
    elbow, tip = forward_kinematics(pos, q)
    problems: list[Problem] = []
    clear = pair_clearance(pos, elbow, tip, graph.pairs)
    for (i, j), c in zip(graph.pairs[clear < 0], clear[clear < 0], strict=True):
        for a, b in ((i, j), (j, i)):
            if off[a]:
                continue
            kind, whose = ("disabled", "disabled positioner") if off[b] else \
                ("end_collision", "positioner")
            problems.append(Problem(int(ids[a]), kind, f"{phase} pose: beta arm overlaps "
                                    f"{whose} {int(ids[b])}'s by {-c:.3f} mm", phase))
    if graph.fiducial_pairs.size:
        fc = fiducial_clearance(pos, elbow, tip, fid.xy, fid.radius, graph.fiducial_pairs)
        for (i, k), c in zip(graph.fiducial_pairs[fc < 0], fc[fc < 0], strict=True):
            if off[i]:
                continue
            problems.append(Problem(int(ids[i]), "fiducial_collision",
                                    f"{phase} pose: beta arm overlaps fiducial {int(k)} at "
                                    f"({fid.xy[k, 0]:.3f}, {fid.xy[k, 1]:.3f}) mm by {-c:.3f} mm",
                                    phase))
    return problems
