"""Robots built as real instruments build them: SDSS-V as built (beta [0, 360], kaiju's
conventions) and a calibrated model per robot (``--vary``: arm lengths, buffers, speeds,
offsets, mixed beta ranges), with fiducials between the robots, from the fold.

    python analysis/bench_instruments.py [--sizes 500 1000 2000] [--seeds 1 2 3]
                                         [--fiducials 60] [--vary 0.05]
                                         [--out analysis/results/bench_instruments.md]

Each field is planned with the default settings on this machine (the cores available,
kernels compiled) and its table verified independently. Ratio: makespan over the
lower bound (the slowest single move at the motors' limits). The targets asked of
these fields: complete, at most 1.20x, at most 20 s per 1,000 robots.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from provenance import provenance

from planner import GenerateSettings, generate, plan, verify
from planner.pipeline.result import UnreachedReason

ROOT = Path(__file__).resolve().parent.parent


def one(label: str, settings: GenerateSettings) -> tuple[str, bool, float, float]:
    scenario = generate(settings)
    t0 = time.perf_counter()
    result = plan(scenario)
    wall = time.perf_counter() - t0
    ok = result.table is not None and verify(scenario, result.table).ok
    reached = scenario.targets.m - len(result.unreached)
    no_path = sum(u.reason is UnreachedReason.NO_PATH for u in result.unreached)
    ratio = result.makespan_s / result.lower_bound_s
    around = result.makespan_s / result.bound_s
    row = (f"| {label} | {settings.n} | {settings.seed} | {reached}/{scenario.targets.m} | "
           f"{len(result.unreached) - no_path} | {no_path} | "
           f"{'yes' if ok else 'NO'} | {ratio:.3f} | {around:.3f} | {wall:.1f} | "
           f"{1000 * wall / settings.n:.1f} | {result.strategy} |")
    return row, ok and no_path == 0, ratio, 1000 * wall / settings.n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--fiducials", type=int, default=60)
    ap.add_argument("--vary", type=float, default=0.05)
    ap.add_argument("--out", type=Path, default=ROOT / "analysis/results/bench_instruments.md")
    args = ap.parse_args(argv)
    kinds = (("SDSS-V as built", 0.0), (f"varied models ({args.vary:g})", args.vary))
    rows, complete, ratios, per_k = [], 0, [], []
    for label, vary in kinds:
        for n in args.sizes:
            for seed in args.seeds:
                row, done, ratio, rate = one(label, GenerateSettings(
                    "sdss5-wok", n, seed=seed, vary=vary, fiducials=args.fiducials))
                rows.append(row)
                complete += done
                ratios.append(ratio)
                per_k.append(rate)
                print(row, flush=True)
    lines = [provenance("bench_instruments.py", sys.argv[1:] if argv is None else argv),
             "# SDSS-V as built and per-robot models", "",
             f"Preset `sdss5-wok` (beta [0, 360], 1.5 mm buffer, 12 deg/s), folded starts, "
             f"{args.fiducials} fiducials between robots; varied: `--vary {args.vary:g}`. "
             "Wall: `plan` with the default settings, 2 cores, kernels compiled.", "",
             "infeasible: targets that no plan can reach (`check`: outside the reach or "
             "ranges, or an end pose on a fiducial or a higher-priority target); no path: "
             "feasible targets the plan does not reach. Bound: the slowest straight "
             "single move at the motors' limits; around: the bound counting the detours "
             "that fiducials force (`static_bound_s`; the same where none is forced).", "",
             f"Every feasible target reached and verified: {complete} of {len(rows)}; "
             "makespan / bound "
             f"{min(ratios):.3f}-{max(ratios):.3f}, {sum(r <= 1.2 for r in ratios)} of "
             f"{len(ratios)} at most 1.20x; wall per 1,000 robots {min(per_k):.1f}-"
             f"{max(per_k):.1f} s, {sum(r <= 20 for r in per_k)} of {len(per_k)} at most "
             "20 s.", "",
             "| field | n | seed | reached | infeasible | no path | verified | "
             "makespan / bound | makespan / around | wall s | s per 1,000 | strategy |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
