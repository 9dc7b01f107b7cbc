"""How far a retract-then-extend plan could go on a random-start field: the
ideal where each positioner folds and then extends without waiting, and the
positioners that cannot fold alone (their fold meets a neighbour whatever it
does), for two folded poses: alpha held at its start, and the planner's
(``planner.pipeline.strategies.staged.folded_pose``: alpha turned against beta's fold by TUCK of it).

    python analysis/fold_alone.py [SCENARIO ...] [--samples 46]

For each positioner, at its motor limits (Ruckig's time-optimal moves): its
single move start -> goal (the bound is the largest), its fold start -> folded
pose, then its extend folded pose -> goal. "ideal" is the largest fold plus
extend of one positioner, against the bound. "cannot fold alone" counts the
positioners whose sweep from the start to the fold (joint-linear, ``--samples``
poses) comes within the buffers of some neighbour's arm both at that
neighbour's start, at its folded pose, and at every pose of its own fold
sweep: they must do something else to retract, whatever the order of the
folds. Prints one line per scenario and folded pose.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from provenance import provenance

from planner import load_scenario
from planner.feasibility.check import check
from planner.model.geometry import forward_kinematics, segment_distance
from planner.model.motion import min_durations
from planner.model.neighbours import neighbour_graph
from planner.pipeline.goals import resolve_goals
from planner.pipeline.settings import PortfolioSettings
from planner.pipeline.strategies.staged import folded_pose

ROOT = Path(__file__).resolve().parent.parent


def _sweep_clearance(pos, pairs, arms_i, arms_j) -> np.ndarray:
    """(P,) mm: the least clearance of each pair (i, j) over every pose of i's
    arms arms_i and of j's arms_j (each (S, N, 2) elbow and tip)."""
    (e_i, t_i), (e_j, t_j) = arms_i, arms_j
    i, j = pairs[:, 0], pairs[:, 1]
    d = segment_distance(e_i[:, None, i], t_i[:, None, i], e_j[None, :, j], t_j[None, :, j])
    return d.min(axis=(0, 1)) - pos.buffer[i] - pos.buffer[j]


def fold_alone(path: Path, samples: int) -> dict[str, dict[str, float]]:
    scenario = load_scenario(path)
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    goal, _ = resolve_goals(scenario, check(scenario), graph)
    single = min_durations(pos, scenario.start, goal)
    held = folded_pose(scenario, PortfolioSettings().tuck)
    held[:, 0] = scenario.start[:, 0]
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    at_start = forward_kinematics(pos, scenario.start[None])
    out = {}
    for name, fold in (("alpha held", held), ("tucked", folded_pose(scenario, PortfolioSettings().tuck))):
        staged = min_durations(pos, scenario.start, fold) + min_durations(pos, fold, goal)
        sweep = forward_kinematics(pos, scenario.start[None] + s * (fold - scenario.start)[None])
        folded = forward_kinematics(pos, fold[None])
        stuck = np.zeros(pos.n, dtype=bool)
        for mover, other in ((0, 1), (1, 0)):           # each side of every pair folds
            pairs = graph.pairs[:, [mover, other]]
            meets = np.ones(len(pairs), dtype=bool)
            for arms in (at_start, folded, sweep):      # whatever the neighbour does
                meets &= _sweep_clearance(pos, pairs, sweep, arms) < 0
            stuck[pairs[meets, 0]] = True
        out[name] = {"n": pos.n, "bound_s": float(single.max()),
                     "ideal": float(staged.max() / single.max()),
                     "cannot_fold_alone": int(stuck.sum())}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path,
                        default=[ROOT / "scenarios" / "moons-batch2-1006.json"])
    parser.add_argument("--samples", type=int, default=46)
    parser.add_argument("--out", type=Path, default=ROOT / "analysis/results/fold_alone.md")
    args = parser.parse_args(argv)
    lines = [provenance("fold_alone.py", sys.argv[1:] if argv is None else argv),
             "# Retract then extend: what folding alone allows", "",
             "ideal: the longest (retract + extend) of single moves, over the lower bound; "
             "cannot fold alone: positioners whose fold meets a neighbour's arm whatever "
             "the neighbour does (at its start, folded or folding).", "",
             "| field | folded pose | n | bound s | ideal | cannot fold alone |",
             "|---|---|---|---|---|---|"]
    for path in args.scenarios:
        for name, r in fold_alone(path, args.samples).items():
            row = (f"| {path.stem} | {name} | {r['n']} | {r['bound_s']:.2f} | "
                   f"{r['ideal']:.3f} | {r['cannot_fold_alone']} |")
            print(row, flush=True)
            lines.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
