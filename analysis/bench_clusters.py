"""Interlocked clusters: small groups of positioners whose straight moves collide,
on several instruments' models, planned with and without the minimum-time NLP stage.

    python analysis/bench_clusters.py [--presets moons sdss5 desi pfs] [--sizes 2 3 4 7]
                                      [--per 3]

A cluster is the ``k`` positioners of a hexagonal patch with random collision-free
start poses and random feasible targets, kept only where the straight joint-space
moves (all at once, each at its own limits) collide: the generator draws seeds in
order until ``--per`` such clusters are found per preset and size. Each is planned
with the default settings and with ``MinTimeSettings(active=False)``; every table is
verified independently. Ratio: makespan over the lower bound (the slowest single
move at the motors' limits).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from provenance import provenance

from planner import GenerateSettings, PlanSettings, generate, plan, verify
from planner.feasibility.check import check
from planner.io.export import table_from_grid
from planner.model.motion import TimingSettings, synchronous_segment
from planner.optimise.mintime import MinTimeSettings

ROOT = Path(__file__).resolve().parent.parent


def direct_move(scenario, goal: np.ndarray):
    """The direct move to ``goal`` (N, 2) deg as a table: every positioner on its
    straight joint-space line under one common time scaling (``direct``'s motion)."""
    times, q = synchronous_segment(scenario.positioners, scenario.start, goal,
                                   TimingSettings())
    return table_from_grid(scenario.positioners.ids, times, q)


def clusters(preset: str, k: int, per: int, max_seeds: int = 400):
    """The first ``per`` interlocked clusters of ``k`` positioners of ``preset``."""
    found = []
    for seed in range(max_seeds):
        s = generate(GenerateSettings(preset=preset, n=k, seed=seed, start="random"))
        checked = check(s)
        if not checked.feasible:
            continue
        if not verify(s, direct_move(s, checked.end_pose)).ok:
            found.append((seed, s))
            if len(found) == per:
                break
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["moons", "sdss5", "desi", "pfs"])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2, 3, 4, 7])
    parser.add_argument("--per", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "analysis/results/bench_clusters.md")
    args = parser.parse_args(argv)
    lines = [provenance("bench_clusters.py", sys.argv[1:] if argv is None else argv),
             "# Interlocked clusters: straight moves collide", "",
             "| preset | k | seed | verified | ratio | ratio without min-time | wall s | "
             "wall without s |", "|---|---|---|---|---|---|---|---|"]
    ratios, before = [], []
    off = PlanSettings(min_time=MinTimeSettings(active=False))
    for preset in args.presets:
        for k in args.sizes:
            for seed, s in clusters(preset, k, args.per):
                t0 = time.perf_counter()
                r = plan(s)
                wall = time.perf_counter() - t0
                t0 = time.perf_counter()
                r0 = plan(s, off)
                wall0 = time.perf_counter() - t0
                ok = r.table is not None and verify(s, r.table).ok
                ratio, ratio0 = r.makespan_s / r.lower_bound_s, r0.makespan_s / r0.lower_bound_s
                ratios.append(ratio)
                before.append(ratio0)
                lines.append(f"| {preset} | {k} | {seed} | {'yes' if ok else 'NO'} | "
                             f"{ratio:.3f} | {ratio0:.3f} | {wall:.1f} | {wall0:.1f} |")
                print(lines[-1], flush=True)
    if ratios:
        lines += ["", f"{len(ratios)} clusters: ratio median {np.median(ratios):.3f}, max "
                  f"{max(ratios):.3f} ({sum(x <= 1.15 for x in ratios)} at most 1.15x); without "
                  f"the min-time stage median {np.median(before):.3f}, max {max(before):.3f} "
                  f"({sum(x <= 1.15 for x in before)} at most 1.15x)."]
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
