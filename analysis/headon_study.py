"""How often does the priority layer resolve a head-on deadlock?

    python analysis/headon_study.py

Two MOONS positioners 25 mm apart; their tips start facing each other between
the bases (gap g, offset y0) and must each end beyond the other's start (depth
d, offset ty). Over a 0.5 mm grid of such configurations with feasible start
and end poses, count: plain APF converges; plain APF stalls but the priority
layer resolves it; both fail. Also the end-pose clearance of each class (a
target inside the other's repulsive zone cannot be reached by the field at all).
Writes analysis/results/headon_study.md.
"""
from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
from provenance import provenance

from planner.feasibility.check import check
from planner.model.generate import PRESETS, positioners_for
from planner.model.geometry import forward_kinematics, inverse_kinematics, pair_clearance
from planner.model.scenario import Fiducials, Scenario, Targets
from planner.pipeline.rollout import rollout
from planner.potential.apf import FieldSettings
from planner.potential.rollout import RolloutSettings

OUT = Path(__file__).resolve().parent / "results" / "headon_study.md"
GRID = ([6.0, 6.5, 7.0], [0.0, 0.5, 1.0], [4.0, 5.0, 6.0, 7.0], [-3.0, -2.0, -1.0, 0.0])


def case(pos, g, y0, d, ty) -> Scenario | None:
    start_xy = np.array([[12.5 - g / 2, y0], [12.5 + g / 2, -y0]])
    target_xy = np.array([[12.5 + g / 2 + d, ty], [12.5 - g / 2 - d, -ty]])
    ik = inverse_kinematics(pos, start_xy)
    if not ik.reachable.all():
        return None
    q0 = np.round(ik.q[np.arange(2), np.argmax(ik.allowed, axis=1)], 6)
    s = Scenario("headon", PRESETS["moons"].robot, pos, q0,
                 Targets(np.arange(2), np.round(target_xy, 6), np.ones(2), np.full((2, 2), np.nan)),
                 Fiducials(np.empty((0, 2)), np.empty(0)))
    return s if check(s).feasible else None


def main() -> int:
    pos = positioners_for(PRESETS["moons"], np.array([[0.0, 0.0], [25.0, 0.0]]))
    classes: dict[str, list[float]] = {"plain APF converges": [], "priority layer resolves": [],
                                       "both fail": []}
    resolved = []
    for g, y0, d, ty in itertools.product(*GRID):
        s = case(pos, g, y0, d, ty)
        if s is None:
            continue
        elbow, tip = forward_kinematics(pos, check(s).end_pose)
        clear = float(pair_clearance(pos, elbow, tip, np.array([[0, 1]]))[0])
        plain = rollout(s, FieldSettings(field="apf"),
                        RolloutSettings(priority_layer=False, t_max_s=40))
        if plain.n_converged == 2:
            classes["plain APF converges"].append(clear)
            continue
        layered = rollout(s, FieldSettings(field="apf"), RolloutSettings(t_max_s=60))
        key = "priority layer resolves" if layered.n_converged == 2 else "both fail"
        classes[key].append(clear)
        if layered.n_converged == 2:
            resolved.append((g, y0, d, ty, layered.motion_time_s))
    lines = [provenance("headon_study.py", sys.argv[1:]),
             "# Head-on deadlocks and the priority layer", "",
             "| outcome | cases | end clearance min mm | median mm | inside the zone |",
             "|---|---|---|---|---|"]
    for k, v in classes.items():
        a = np.array(v) if v else np.array([np.nan])
        lines.append(f"| {k} | {len(v)} | {np.nanmin(a):.2f} | {np.nanmedian(a):.2f} | "
                     f"{np.mean(a < 0.85) if v else 0:.0%} |")
    lines += ["", "Resolved by the layer (g, y0, d, ty mm; motion time s): "
              + "; ".join(f"({g}, {y0}, {d}, {ty}): {t:.1f}" for g, y0, d, ty, t in resolved), ""]
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
