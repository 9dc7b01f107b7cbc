"""Batch throughput: a batch of N fields on W local Dask workers against the sum of the
fields' one-process wall times, divided by W.

    python analysis/bench_batch.py [--fields 8] [--n 200] [--start folded] [--workers 1 2]
                                   [--reps 3] [--out analysis/results/bench_batch.md]

The fields are generated MOONS fields of ``--n`` robots (``--start`` poses), seeds 1..N.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from provenance import provenance  # noqa: E402

import planner  # noqa: E402


def alone_walls(paths: list[Path]) -> list[float]:
    """Each field planned alone on one process (after one warm-up plan), s."""
    one = planner.PlanSettings()
    one = replace(one, schedule=replace(one.schedule, workers=1))
    planner.plan(planner.load_scenario(paths[0]), one)
    walls = []
    for path in paths:
        t0 = time.perf_counter()
        planner.plan(planner.load_scenario(path), one)
        walls.append(time.perf_counter() - t0)
    return walls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=int, default=8)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--start", choices=("folded", "random"), default="folded")
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--reps", type=int, default=3,
                    help="rounds of (fields alone, each batch), to take medians over")
    ap.add_argument("--cores-per-field", type=int, default=None,
                    help="BatchSettings.cores_per_field (default: all the workers' cores)")
    ap.add_argument("--out", default=str(ROOT / "analysis/results/bench_batch.md"))
    args = ap.parse_args(argv)
    totals: list[float] = []
    longest: list[float] = []
    runs: dict[int, list[tuple[float, float, bool]]] = {w: [] for w in args.workers}
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for seed in range(1, args.fields + 1):
            path = Path(tmp) / f"moons{args.n}-s{seed}.json"
            planner.write_scenario(planner.generate(planner.GenerateSettings(
                "moons", args.n, seed=seed, start=args.start)), path)
            paths.append(path)
        for rep in range(args.reps):     # interleaved: the machine's drift hits all alike
            walls = alone_walls(paths)
            totals.append(sum(walls))
            longest.append(max(walls))
            for w in args.workers:
                t0 = time.perf_counter()
                result = planner.run_batch(paths, Path(tmp) / f"out-{w}-{rep}",
                                           planner.BatchSettings(
                    workers=w, cores_per_field=args.cores_per_field))
                runs[w].append((time.perf_counter() - t0, result.startup_s, result.ok))
            print(rep, totals[-1], {w: r[-1] for w, r in runs.items()}, flush=True)
    total, top = statistics.median(totals), statistics.median(longest)
    lines = [provenance("bench_batch.py", sys.argv[1:] if argv is None else argv),
             "# Batch throughput", "",
             f"{args.fields} generated MOONS fields of {args.n} robots, {args.start} starts, "
             "on a local Dask cluster of W worker processes, each field's plan "
             + (f"on {args.cores_per_field} process(es)" if args.cores_per_field else
                "in one process while every worker has a field, the last ones left "
                "running taking the idle workers' cores (the batch's job server)")
             + f". Medians of {args.reps} "
             "rounds, each round planning the fields alone on one process one after "
             f"another (sum: {total:.1f} s; rounds {min(totals):.1f}-{max(totals):.1f} s), "
             "then each batch. Start-up: starting the cluster and warming its workers up "
             "(loading the compiled kernels), before the first field is handed out. "
             "Every ratio is a round's batch against the same round's fields alone, "
             "given as the median over the rounds and their range. Ratio: (batch wall - "
             "start-up) / (sum alone / W); with start-up: batch wall / (sum alone / W). "
             "No order of the fields can finish before the longest field alone "
             f"(median {top:.1f} s), hence the ratio to max(sum / W, longest); within "
             "1.25x: the rounds whose batch, start-up aside, took at most 1.25 x sum / W.",
             "",
             "| W | batch wall s | start-up s | sum alone / W s | ratio | with start-up "
             "| ratio to max(sum / W, longest) | within 1.25x | all complete |",
             "|---|---|---|---|---|---|---|---|---|"]

    def spread(values: list[float]) -> str:
        return (f"{statistics.median(values):.2f} "
                f"({min(values):.2f}-{max(values):.2f})")

    for w, r in runs.items():
        wall = statistics.median(x[0] for x in r)
        startup = statistics.median(x[1] for x in r)
        rounds = list(zip(r, totals, longest, strict=True))
        ratios = [(x[0] - x[1]) / (t / w) for x, t, _ in rounds]
        with_startup = [x[0] / (t / w) for x, t, _ in rounds]
        to_longest = [(x[0] - x[1]) / max(t / w, top_r) for x, t, top_r in rounds]
        within = sum(q <= 1.25 for q in ratios)
        lines.append(f"| {w} | {wall:.1f} | {startup:.1f} | {total / w:.1f} | "
                     f"{spread(ratios)} | {spread(with_startup)} | {spread(to_longest)} | "
                     f"{within} of {len(ratios)} | {all(x[2] for x in r)} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
