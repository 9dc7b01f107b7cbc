"""How far a retract-then-extend plan could go on a random-start field: the
ideal with alpha held while beta folds, and the positioners for which that
cannot be (beta folding alone meets a neighbour whatever it does).

    python analysis/fold_alone.py [SCENARIO ...] [--samples 46]

For each positioner, at its motor limits (Ruckig's time-optimal moves): its
single move start -> goal (the bound is the largest), its fold start -> folded
pose (beta only), then its extend folded pose -> goal. "ideal staged" is the
largest fold plus extend of one positioner, against the bound. "cannot fold
alone" counts the positioners whose beta sweep from the start to the fold
(``--samples`` poses) comes within the buffers of some neighbour's arm both
at that neighbour's start, at its folded pose, and at every pose of its own
fold sweep: they must move alpha to retract, whatever the order of the folds.
Prints one line per scenario.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from planner import load_scenario
from planner.check import check
from planner.geometry import forward_kinematics, segment_distance
from planner.neighbours import neighbour_graph
from planner.plan import folded_pose, resolve_goals
from planner.timing import min_durations

ROOT = Path(__file__).resolve().parent.parent


def _sweep_clearance(pos, pairs, arms_i, arms_j) -> np.ndarray:
    """(P,) mm: the least clearance of each pair (i, j) over every pose of i's
    arms arms_i and of j's arms_j (each (S, N, 2) elbow and tip)."""
    (e_i, t_i), (e_j, t_j) = arms_i, arms_j
    i, j = pairs[:, 0], pairs[:, 1]
    d = segment_distance(e_i[:, None, i], t_i[:, None, i], e_j[None, :, j], t_j[None, :, j])
    return d.min(axis=(0, 1)) - pos.buffer[i] - pos.buffer[j]


def fold_alone(path: Path, samples: int) -> dict[str, float]:
    scenario = load_scenario(path)
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    goal, _ = resolve_goals(scenario, check(scenario), graph)
    fold = folded_pose(scenario)
    single = min_durations(pos, scenario.start, goal)
    staged = min_durations(pos, scenario.start, fold) + min_durations(pos, fold, goal)
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    sweep = forward_kinematics(pos, scenario.start[None] + s * (fold - scenario.start)[None])
    at_start = forward_kinematics(pos, scenario.start[None])
    folded = forward_kinematics(pos, fold[None])
    stuck = np.zeros(pos.n, dtype=bool)
    for mover, other in ((0, 1), (1, 0)):           # each side of every pair folds
        pairs = graph.pairs[:, [mover, other]]
        meets = np.ones(len(pairs), dtype=bool)
        for arms in (at_start, folded, sweep):      # whatever the neighbour does
            meets &= _sweep_clearance(pos, pairs, sweep, arms) < 0
        stuck[pairs[meets, 0]] = True
    bound = float(single.max())
    return {"n": pos.n, "bound_s": bound, "ideal_staged": float(staged.max()) / bound,
            "cannot_fold_alone": int(stuck.sum())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path,
                        default=[ROOT / "scenarios" / "moons-batch2-1006.json"])
    parser.add_argument("--samples", type=int, default=46)
    args = parser.parse_args(argv)
    for path in args.scenarios:
        r = fold_alone(path, args.samples)
        print(f"{path.stem}: n {r['n']}, bound {r['bound_s']:.2f} s, ideal staged "
              f"{r['ideal_staged']:.3f}x, cannot fold alone {r['cannot_fold_alone']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
