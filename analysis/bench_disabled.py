"""Fields with stuck robots: 3-5 % of the positioners disabled at random poses, on
SDSS-V as built (beta [0, 360]) and on varied per-robot models, planned and verified.

    python analysis/bench_disabled.py [--sizes 150 500 1000] [--seeds 1 2] [--kinds 0 1 2]

For each field: the disabled count; targets; reached; lost to a disabled positioner
(on it, over its arm, or cut off from its start by it: reason ``disabled``); other
unreached; the independent verification (which rejects any motion of a disabled
robot); makespan over the bound (the largest single move of the robots that move);
wall time of ``plan`` on this machine (the cores available, kernels compiled).
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from provenance import provenance

from planner import GenerateSettings, generate, plan, verify

ROOT = Path(__file__).resolve().parent.parent
KINDS = (("sdss5-wok", 0.0, 0, "folded", 0.04), ("sdss5-wok", 0.05, 0, "folded", 0.03),
         ("moons", 0.05, 0, "random", 0.05))


def one(preset: str, vary: float, fiducials: int, start: str, stuck: float, n: int,
        seed: int) -> str:
    scenario = generate(GenerateSettings(preset=preset, n=n, seed=seed, vary=vary,
                                         fiducials=fiducials, start=start, disabled=stuck))
    t0 = time.perf_counter()
    result = plan(scenario)
    wall = time.perf_counter() - t0
    reasons = Counter(u.reason.value for u in result.unreached)
    ok = result.table is not None and verify(scenario, result.table).ok
    ratio = result.makespan_s / result.lower_bound_s if result.lower_bound_s > 0 else float("nan")
    return (f"| {preset}{' varied' if vary else ''} {start} | {n} | {seed} | "
            f"{int(scenario.positioners.disabled.sum())} | {scenario.targets.m} | "
            f"{scenario.targets.m - len(result.unreached)} | {reasons.get('disabled', 0)} | "
            f"{len(result.unreached) - reasons.get('disabled', 0)} | {'yes' if ok else 'NO'} | "
            f"{ratio:.3f} | {wall:.1f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[150, 500, 1000])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--kinds", type=int, nargs="+", default=list(range(len(KINDS))),
                        help="rows of KINDS: 0 SDSS-V as built, 1 varied models, "
                        "2 varied MOONS from random starts")
    parser.add_argument("--out", type=Path, default=ROOT / "analysis/results/bench_disabled.md")
    args = parser.parse_args(argv)
    lines = [provenance("bench_disabled.py", sys.argv[1:] if argv is None else argv),
             "# Fields with disabled (stuck) robots", "",
             "lost: targets reported `disabled` (on a stuck robot, over its arm, or cut off "
             "from the start by it: no path exists); other: any other unreached target.", "",
             "| field | n | seed | disabled | targets | reached | lost | other | verified | "
             "makespan / bound | wall s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    plan(generate(GenerateSettings(preset="moons", n=8, seed=0, disabled=0.2)))  # compile
    for preset, vary, fid, start, stuck in (KINDS[k] for k in args.kinds):
        for n in args.sizes:
            for seed in args.seeds:
                lines.append(one(preset, vary, fid, start, stuck, n, seed))
                print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
