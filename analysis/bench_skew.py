"""What robustness to late starts costs: each bundled field planned, then made robust
to starts up to S late (``plan --skew-s S``) for S = 0.1, 0.5 and 1 s.

    python analysis/bench_skew.py [SCENARIO ...] [--skews 0.1 0.5 1]

For each field and S: whether start offsets alone make it robust (every lag of every
neighbour pair in [-S, S] certified clear by ``planner.skew.verify_skew``), the
makespan against the plan without late starts, the offsets' largest value, and the
wall time of the late-start stage. Where offsets cannot (two positioners whose paths
cross each other's start and end poses are clear only in a lag window narrower than
2 S), the reason is given: such fields need other paths, not other start times.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from provenance import provenance

from planner import load_scenario, plan
from planner.pipeline.late_starts import LateStartSettings, robust_to_late_starts

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("headon-2", "contention-7", "moons-0100", "moons-batch2-0250", "sdss5-0500",
          "moons-batch1-0449")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path,
                        default=[ROOT / "scenarios" / f"{f}.json" for f in FIELDS])
    parser.add_argument("--skews", type=float, nargs="+", default=[0.1, 0.5, 1.0])
    parser.add_argument("--out", type=Path, default=ROOT / "analysis/results/bench_skew.md")
    args = parser.parse_args(argv)
    lines = [provenance("bench_skew.py", sys.argv[1:] if argv is None else argv),
             "# Robust to late starts: what it costs", "",
             "| field | n | S s | robust | makespan s | without late starts s | cost | "
             "largest offset s | wall s | detail |", "|---|---|---|---|---|---|---|---|---|---|"]
    for path in args.scenarios:
        scenario = load_scenario(path)
        nominal = plan(scenario)
        for s in args.skews:
            t0 = time.perf_counter()
            robust = robust_to_late_starts(scenario, nominal.table, LateStartSettings(skew_s=s))
            wall = time.perf_counter() - t0
            ok = robust.table is not None
            mk = robust.table.makespan_s if ok else float("nan")
            lines.append(f"| {scenario.name} | {scenario.n} | {s:g} | {'yes' if ok else 'no'} | "
                         f"{mk:.3f} | {nominal.makespan_s:.3f} | "
                         f"{(mk / nominal.makespan_s - 1) * 100:+.1f} % | "
                         f"{robust.offsets_s.max():.3f} | {wall:.1f} | {robust.detail} |")
            print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
