"""Fingerprints of plans: sha256 of the command table, makespan and wall time on a
fixed set of fields of every preset, so that a refactoring can show it changed no plan.

    python analysis/fingerprint.py [--out analysis/results/fingerprints.md] [--only NAME ...]

Every field is planned with the default settings; the table is written to a temporary
file exactly as ``planner plan`` writes it and hashed. Two runs of the same code give
the same hashes; a different hash means a different plan.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from provenance import provenance  # noqa: E402

import planner  # noqa: E402

BUNDLED = ("swap-2", "headon-2", "contention-7", "moons-0100", "moons-batch1-0052",
           "moons-batch2-0054", "moons-batch1-0234", "sdss5-0500")
#: (preset, n, seed, start)
GENERATED = (("sdss5", 200, 1, "folded"), ("moons", 200, 2, "folded"),
             ("desi", 300, 1, "folded"), ("pfs", 300, 1, "folded"),
             ("nextgen", 300, 1, "folded"), ("desi", 1000, 1, "random"),
             ("pfs", 500, 2, "random"), ("moons", 150, 3, "random"))


def fields() -> list[tuple[str, Callable[[], planner.Scenario]]]:
    out: list[tuple[str, Callable[[], planner.Scenario]]] = [
        (name, lambda name=name: planner.load_scenario(ROOT / "scenarios" / f"{name}.json"))
        for name in BUNDLED]
    for preset, n, seed, start in GENERATED:
        st = planner.GenerateSettings(preset=preset, n=n, seed=seed, start=start)
        out.append((f"{preset}-{n}-s{seed}-{start}", lambda st=st: planner.generate(st)))
    return out


def fingerprint(scenario: planner.Scenario) -> dict[str, object]:
    t0 = time.perf_counter()
    result = planner.plan(scenario)
    wall = time.perf_counter() - t0
    if result.table is None:
        return {"sha256": "-", "makespan_s": float("nan"), "wall_s": wall,
                "status": result.status.value}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "commands.csv"
        planner.write_commands(result.table, path)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"sha256": digest, "makespan_s": result.makespan_s, "wall_s": wall,
            "status": result.status.value}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "analysis/results/fingerprints.md"))
    ap.add_argument("--only", nargs="*", help="field names to run (default all)")
    args = ap.parse_args(argv)
    lines = [provenance("fingerprint.py", argv if argv is not None else sys.argv[1:]),
             "# Plan fingerprints", "",
             "sha256 of `commands.csv` (first 16 hex digits) as `planner plan` writes it,",
             "default settings.", "",
             "| field | status | sha256 | makespan s | wall s |", "|---|---|---|---|---|"]
    for name, make in fields():
        if args.only and name not in args.only:
            continue
        fp = fingerprint(make())
        row = (f"| {name} | {fp['status']} | {str(fp['sha256'])[:16]} | "
               f"{fp['makespan_s']:.6f} | {fp['wall_s']:.2f} |")
        print(row, flush=True)
        lines.append(row)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
