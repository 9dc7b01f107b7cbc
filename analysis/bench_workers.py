"""The same plan on any number of cores: wall time and makespan of ``plan`` with 1 and 2
worker processes (``ScheduleSettings.workers``), and whether the command tables are
byte-identical.

    python analysis/bench_workers.py [--workers 1 2] [--only NAME ...]
                                     [--out analysis/results/bench_workers.md]

Fields: those of ``fingerprint.py`` and the random-start MOONS batch field of 106.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fingerprint import fields  # noqa: E402
from provenance import provenance  # noqa: E402

import planner  # noqa: E402

EXTRA = ("moons-batch1-0106",)


def planned(scenario: planner.Scenario, workers: int) -> tuple[str, float, float]:
    """(sha256 of commands.csv, makespan s, wall s) with ``workers`` processes."""
    st = planner.PlanSettings()
    st = replace(st, schedule=replace(st.schedule, workers=workers))
    t0 = time.perf_counter()
    result = planner.plan(scenario, st)
    wall = time.perf_counter() - t0
    if result.table is None:
        return "-", float("nan"), wall
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "commands.csv"
        planner.write_commands(result.table, path)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return digest, result.makespan_s, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--only", nargs="*", help="field names to run (default all)")
    ap.add_argument("--out", default=str(ROOT / "analysis/results/bench_workers.md"))
    args = ap.parse_args(argv)
    todo = fields() + [(name, lambda name=name: planner.load_scenario(
        ROOT / "scenarios" / f"{name}.json")) for name in EXTRA]
    counts = args.workers
    head = (["field", "positioners"] + [f"wall s ({w})" for w in counts]
            + [f"makespan s ({w})" for w in counts] + ["identical tables"])
    lines = [provenance("bench_workers.py", sys.argv[1:] if argv is None else argv),
             "# Plans on 1 and 2 worker processes", "",
             "Default settings but `ScheduleSettings.workers`; wall time of `plan` in this "
             "process (kernels compiled beforehand).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ratios = []
    for name, make in todo:
        if args.only and name not in args.only:
            continue
        scenario = make()
        runs = [planned(scenario, w) for w in counts]
        same = len({sha for sha, _, _ in runs}) == 1
        ratios.append(runs[0][2] / max(runs[-1][2], 1e-9))
        row = ([name, str(scenario.n)] + [f"{wall:.2f}" for _, _, wall in runs]
               + [f"{mk:.3f}" for _, mk, _ in runs] + ["yes" if same else "NO"])
        print(" | ".join(row), flush=True)
        lines.append("| " + " | ".join(row) + " |")
    if ratios:
        lines += ["", f"Wall time on {counts[0]} over {counts[-1]} worker processes: "
                  f"median {sorted(ratios)[len(ratios) // 2]:.2f}, max {max(ratios):.2f}."]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
