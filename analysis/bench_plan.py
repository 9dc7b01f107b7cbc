"""Benchmark ``planner plan``: completeness, makespan over the lower bound, wall time
per stage, on bundled scenarios and generated fields.

    python analysis/bench_plan.py [--bundled NAME ...] [--presets P ...] [--sizes N ...]
                                  [--seeds S ...] [--out analysis/results/bench_plan.md]

Prints one line per field as it finishes and writes a Markdown table (and a CSV
beside it) with the distribution of makespan / bound over the complete fields.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np
from provenance import provenance

from planner import load_scenario
from planner.model.generate import GenerateSettings, generate
from planner.pipeline.plan import plan

ROOT = Path(__file__).resolve().parent.parent
#: schedule_s: the ``scheduled`` strategy's time (tried or not); winner_s: the
#: winning strategy's (its verification apart); tried: the strategies run; reached:
#: targets reached / targets.
COLUMNS = ("field", "n", "status", "reached", "strategy", "makespan_s", "lower_bound_s", "ratio",
           "schedule_s", "winner_s", "verify_s", "total_s", "tried")


def run(scenario) -> dict[str, object]:
    t0 = time.perf_counter()
    r = plan(scenario)
    total = time.perf_counter() - t0
    ratio = r.makespan_s / r.lower_bound_s if r.table is not None else float("nan")
    verify_s = sum(v for k, v in r.timings_s.items() if k.startswith("verify"))
    return {"field": scenario.name, "n": scenario.n, "status": r.status.value,
            "reached": f"{r.targets - len(r.unreached)}/{r.targets}",
            "strategy": r.strategy or "-", "makespan_s": round(r.makespan_s, 2),
            "lower_bound_s": round(r.lower_bound_s, 2), "ratio": round(ratio, 3),
            "schedule_s": round(r.timings_s.get("scheduled", float("nan")), 2),
            "winner_s": round(r.timings_s.get(r.strategy or "", float("nan")), 2),
            "verify_s": round(verify_s, 2), "total_s": round(total, 2),
            "tried": "/".join(a.strategy for a in r.attempts if a.wall_time_s > 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundled", nargs="*", default=["swap-2", "headon-2", "contention-7",
                                                     "moons-0100", "moons-batch1-0052",
                                                     "moons-batch2-0054", "sdss5-0500",
                                                     "moons-batch1-0106"])
    ap.add_argument("--presets", nargs="*", default=["sdss5", "moons", "desi", "pfs", "nextgen"])
    ap.add_argument("--sizes", nargs="*", type=int, default=[50, 200])
    ap.add_argument("--seeds", nargs="*", type=int, default=[1, 2])
    ap.add_argument("--out", default=str(ROOT / "analysis/results/bench_plan.md"))
    args = ap.parse_args(argv)
    fields = [lambda name=name: load_scenario(ROOT / "scenarios" / f"{name}.json")
              for name in args.bundled]
    fields += [lambda p=p, n=n, s=s: generate(GenerateSettings(preset=p, n=n, seed=s))
               for p in args.presets for n in args.sizes for s in args.seeds]
    command = " ".join([""] + (argv if argv is not None else sys.argv[1:]))
    rows = []
    print(" ".join(f"{c:>14}" for c in COLUMNS))
    for make in fields:
        row = run(make())
        rows.append(row)
        print(" ".join(f"{row[c]!s:>14}" for c in COLUMNS), flush=True)
        # (written after every field: a long run stopped early keeps what it measured)
        _write(rows, Path(args.out), command)
    return 0


def _write(rows: list[dict[str, object]], out: Path, command: str = "") -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    done = [r for r in rows if r["status"] == "complete"]
    ratios = np.array([r["ratio"] for r in done], float)
    lines = [provenance("bench_plan.py", command.split()), "# `planner plan` benchmark", "",
             "Default settings; times in s; `tried`: the strategies run, in order.",
             "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(r[c]) for c in COLUMNS) + " |" for r in rows]
    lines += ["", f"Complete: {len(done)} of {len(rows)} fields."]
    if len(ratios):
        q = np.percentile(ratios, [0, 25, 50, 75, 100])
        lines.append("Makespan / lower bound over the complete fields: min {:.3f}, "
                     "quartiles {:.3f} / {:.3f} / {:.3f}, max {:.3f}.".format(*q))
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
