"""Batch throughput: a batch of N fields on W local Dask workers against the sum of the
fields' one-process wall times, divided by W.

    python analysis/bench_batch.py [--fields 8] [--n 200] [--start folded] [--workers 1 2]
                                   [--out analysis/results/bench_batch.md]

The fields are generated MOONS fields of ``--n`` robots (``--start`` poses), seeds 1..N.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from provenance import provenance  # noqa: E402

import planner  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=int, default=8)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--start", choices=("folded", "random"), default="folded")
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--out", default=str(ROOT / "analysis/results/bench_batch.md"))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for seed in range(1, args.fields + 1):
            path = Path(tmp) / f"moons{args.n}-s{seed}.json"
            planner.write_scenario(planner.generate(planner.GenerateSettings(
                "moons", args.n, seed=seed, start=args.start)), path)
            paths.append(path)
        one = planner.PlanSettings()
        one = replace(one, schedule=replace(one.schedule, workers=1))
        alone = []
        for path in paths:             # each field alone, one process
            t0 = time.perf_counter()
            planner.plan(planner.load_scenario(path), one)
            alone.append(time.perf_counter() - t0)
        total = sum(alone)
        rows = []
        for w in args.workers:
            t0 = time.perf_counter()
            result = planner.run_batch(paths, Path(tmp) / f"out-{w}",
                                       planner.BatchSettings(workers=w))
            wall = time.perf_counter() - t0
            rows.append((w, wall, total / w, wall / (total / w), result.ok))
            print(rows[-1], flush=True)
    lines = [provenance("bench_batch.py", sys.argv[1:] if argv is None else argv),
             "# Batch throughput", "",
             f"{args.fields} generated MOONS fields of {args.n} robots, {args.start} starts; "
             f"sum of their one-process wall times {total:.1f} s "
             f"(each {min(alone):.1f}-{max(alone):.1f} s). Batch wall time includes the "
             "local cluster's start-up.", "",
             "| workers | batch wall s | sum / workers s | ratio | all complete |",
             "|---|---|---|---|---|"]
    lines += [f"| {w} | {wall:.1f} | {ideal:.1f} | {ratio:.2f} | {ok} |"
              for w, wall, ideal, ratio, ok in rows]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
