"""Does the pre-check (the completeness equation, stage one of ``plan``) predict which
neighbourhoods need more than a direct move?

    python analysis/precheck_vs_direct.py [--out analysis/results/precheck_vs_direct.md]

Fields: the bundled scenarios and generated fields of five presets (folded and random
starts). On each field:

- prediction: ``plan``'s pre-check, :func:`planner.feasibility.completeness.predict`
  around the checked end poses; a neighbourhood (a positioner and its neighbours) is
  predicted to need more than a direct move when it is predicted incomplete;
- truth: the direct move (every positioner on its straight joint-space line under one
  common time scaling, the ``direct`` strategy's motion), verified; a neighbourhood
  needs more than it when one of its members collides in it (with a positioner or a
  fiducial).

Positive = needs more than a direct move. Counted per neighbourhood and per positioner
(predicted: a member of a flagged neighbourhood; truth: collides in the direct move).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_clusters import direct_move  # noqa: E402
from provenance import provenance  # noqa: E402

import planner  # noqa: E402
from planner.feasibility.check import check  # noqa: E402
from planner.feasibility.completeness import predict  # noqa: E402
from planner.model.neighbours import neighbour_graph  # noqa: E402
from planner.verification import verify  # noqa: E402

BUNDLED = ("headon-2", "swap-2", "contention-7", "moons-0100", "sdss5-0500",
           "moons-batch1-0052", "moons-batch1-0106", "moons-batch1-0234",
           "moons-batch2-0054", "moons-batch2-0114", "moons-batch2-0250")
GENERATED = tuple((preset, n, start) for preset in ("moons", "sdss5", "desi", "pfs",
                                                    "nextgen")
                  for n, start in ((300, "folded"), (150, "random")))


def colliding(scenario: planner.Scenario, goal: np.ndarray) -> set[int]:
    """Ids of the positioners that collide in the direct move to ``goal`` (N, 2) deg."""
    result = verify(scenario, direct_move(scenario, goal))
    ids: set[int] = set()
    for v in result.violations:
        if v.kind in ("collision", "fiducial_collision"):
            ids.add(v.positioner)
            if v.kind == "collision" and v.other is not None:
                ids.add(v.other)
    return ids


def field_counts(scenario: planner.Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(2, 2) confusion counts per neighbourhood and per positioner:
    [[TP, FP], [FN, TN]] with positive = needs more than a direct move."""
    graph = neighbour_graph(scenario.positioners, scenario.fiducials)
    checked = check(scenario, graph)
    prediction = predict(scenario, checked=checked, graph=graph)
    hit = colliding(scenario, checked.end_pose)
    flagged_ids: set[int] = set()
    hoods = np.zeros((2, 2), dtype=int)
    for h in prediction.neighbourhoods:
        predicted = h in prediction.incomplete
        truth = any(m in hit for m in h.members)
        hoods[int(not predicted), int(not truth)] += 1
        if predicted:
            flagged_ids.update(h.members)
    robots = np.zeros((2, 2), dtype=int)
    for pid in scenario.positioners.ids.tolist():
        robots[int(pid not in flagged_ids), int(pid not in hit)] += 1
    return hoods, robots


def table(title: str, c: np.ndarray) -> list[str]:
    tp, fp, fn, tn = c[0, 0], c[0, 1], c[1, 0], c[1, 1]
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    return [f"### {title}", "",
            "| | needs more than a direct move | direct move is clear |", "|---|---|---|",
            f"| predicted incomplete (flagged) | {tp} (TP) | {fp} (FP) |",
            f"| predicted complete | {fn} (FN) | {tn} (TN) |", "",
            f"Precision {precision:.2f}, recall {recall:.2f}, accuracy "
            f"{(tp + tn) / c.sum():.2f}.", ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "analysis/results/precheck_vs_direct.md"))
    args = ap.parse_args(argv)
    fields: list[tuple[str, planner.Scenario]] = [
        (name, planner.load_scenario(ROOT / "scenarios" / f"{name}.json")) for name in BUNDLED]
    fields += [(f"{preset}-{n}-{start}", planner.generate(planner.GenerateSettings(
        preset, n, seed=1, start=start))) for preset, n, start in GENERATED]
    rows, hoods, robots = [], np.zeros((2, 2), int), np.zeros((2, 2), int)
    for name, scenario in fields:
        h, r = field_counts(scenario)
        hoods += h
        robots += r
        rows.append(f"| {name} | {scenario.n} | {h[0, 0]} | {h[0, 1]} | {h[1, 0]} | "
                    f"{h[1, 1]} | {r[0, 0] + r[1, 0]} |")
        print(rows[-1], flush=True)
    lines = [provenance("precheck_vs_direct.py", sys.argv[1:] if argv is None else argv),
             "# Does the pre-check predict which neighbourhoods need more than a direct "
             "move?", "",
             "Prediction: `plan`'s pre-check (the completeness equation around the checked "
             "end poses, CAPF, capsule repulsion, tolerance 0.1 mm). Truth: the direct "
             "move (straight joint-space lines, one common time scaling) verified; a "
             "neighbourhood needs more when one of its members collides in it. "
             f"{len(fields)} fields: {len(BUNDLED)} bundled, and generated fields of "
             "five presets (seed 1; 300 robots from the fold, 150 from random starts).",
             "", *table("Per neighbourhood", hoods), *table("Per positioner", robots),
             "## Per field (neighbourhoods)", "",
             "| field | N | TP | FP | FN | TN | positioners colliding in the direct move |",
             "|---|---|---|---|---|---|---|", *rows]
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
