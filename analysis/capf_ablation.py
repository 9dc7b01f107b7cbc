"""What do CAPF warm starts contribute to ``plan``? An ablation.

    python analysis/capf_ablation.py [--sizes 2 3 7] [--per 2] [--n 60 100]
                                     [--out analysis/results/capf_ablation.md]
    python analysis/capf_ablation.py --warm-starts [--out analysis/results/capf_warm_starts.md]

CAPF rollouts are the warm start of two whole-field strategies: ``refined`` (SCP from
the rollout) and ``refined-blend`` (from half the rollout and half the straight
lines); they run on fields of at most ``PlanSettings.whole_field_max`` positioners,
after ``direct`` and the schedule, where those left no plan or one above
``short_enough`` times the bound. Each field is planned with the default strategies
and without those two; every table is verified.

Fields: the bundled scenarios of at most 150 positioners, interlocked clusters (the
generator of ``bench_clusters.py``: groups whose straight moves collide, four
presets), and generated random-start fields of ``--n`` robots (moons, sdss5, pfs,
seed 1).

With ``--warm-starts``: the whole-field SCP alone, from the CAPF rollout
(``refined``) against from the straight lines (``refined-straight``), on the same
fields (those of at most ``whole_field_max`` positioners): what the rollout is worth
as a warm start where the SCP runs.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_clusters import clusters  # noqa: E402
from provenance import provenance  # noqa: E402

import planner  # noqa: E402
from planner.pipeline.result import PlanStatus  # noqa: E402

BUNDLED = ("headon-2", "swap-2", "contention-7", "moons-0100", "moons-batch1-0052",
           "moons-batch1-0106", "moons-batch2-0054", "moons-batch2-0114")
CAPF = ("refined", "refined-blend")


def run(scenario: planner.Scenario, settings: planner.PlanSettings) -> dict:
    t0 = time.perf_counter()
    result = planner.plan(scenario, settings)
    wall = time.perf_counter() - t0
    table = result.table
    ok = table is not None and planner.verify(scenario, table).ok
    tried = [a.strategy for a in result.attempts if a.strategy in CAPF]
    return {"complete": ok and result.status is PlanStatus.COMPLETE, "wall": wall, "strategy": result.strategy,
            "ratio": table.makespan_s / result.lower_bound_s if table is not None else None,
            "capf_ran": bool(tried)}


def cell(r: dict) -> str:
    ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"
    return f"{'yes' if r['complete'] else 'NO'} | {ratio} | {r['wall']:.1f} | {r['strategy']}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", type=int, default=[2, 3, 7])
    ap.add_argument("--per", type=int, default=2)
    ap.add_argument("--n", nargs="+", type=int, default=[60, 100])
    ap.add_argument("--warm-starts", action="store_true",
                    help="compare the SCP from the CAPF rollout with the SCP from the "
                         "straight lines")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    name = "capf_warm_starts.md" if args.warm_starts else "capf_ablation.md"
    args.out = args.out or str(ROOT / "analysis/results" / name)
    fields = [(name, planner.load_scenario(ROOT / "scenarios" / f"{name}.json"))
              for name in BUNDLED]
    for preset in ("moons", "sdss5", "desi", "pfs"):
        for k in args.sizes:
            fields += [(f"{preset}-cluster{k}-s{seed}", s)
                       for seed, s in clusters(preset, k, args.per)]
    fields += [(f"{preset}-{n}-random", planner.generate(planner.GenerateSettings(
        preset, n, seed=1, start="random"))) for preset in ("moons", "sdss5", "pfs")
               for n in args.n]
    with_capf = planner.PlanSettings()
    without = replace(with_capf, strategies=tuple(s for s in with_capf.strategies
                                                  if s not in CAPF))
    if args.warm_starts:
        with_capf = replace(with_capf, strategies=("refined",))
        without = replace(with_capf, strategies=("refined-straight",))
        fields = [(n, s) for n, s in fields if s.n <= with_capf.whole_field_max]
    rows, counts = [], {"ran": 0, "won": 0, "shorter": 0, "longer": 0, "rescued": 0}
    for name, scenario in fields:
        a, b = run(scenario, with_capf), run(scenario, without)
        counts["ran"] += a["capf_ran"]
        counts["won"] += a["strategy"] in CAPF
        if a["ratio"] is not None and b["ratio"] is not None:
            counts["shorter"] += a["ratio"] < b["ratio"] - 1e-9
            counts["longer"] += a["ratio"] > b["ratio"] + 1e-9
        counts["rescued"] += a["complete"] and not b["complete"]
        rows.append(f"| {name} | {scenario.n} | {cell(a)} | {'yes' if a['capf_ran'] else 'no'}"
                    f" | {cell(b)} |")
        print(rows[-1], flush=True)
    title = ("# The whole-field SCP from the CAPF rollout (with) and from the straight "
             "lines (without)" if args.warm_starts else "# CAPF warm starts: with and without")
    what = ("With: `strategies=('refined',)`; without: `('refined-straight',)`."
            if args.warm_starts else
            f"Without: `PlanSettings.strategies` less {', '.join(CAPF)}.")
    lines = [provenance("capf_ablation.py", sys.argv[1:] if argv is None else argv),
             title, "",
             f"{len(fields)} fields: {len(BUNDLED)} bundled, interlocked clusters of "
             f"{args.sizes} positioners ({args.per} per preset and size; moons, sdss5, "
             f"desi, pfs), random-start fields of {args.n} (moons, sdss5, pfs). "
             f"{what} Ratio: makespan "
             "over the lower bound; every table verified; wall on 2 worker processes "
             "(noisy machine: walls vary by about 15 % run to run).", "",
             f"CAPF strategies ran on {counts['ran']} fields and won {counts['won']}; "
             f"with them the plan was shorter on {counts['shorter']} fields, longer on "
             f"{counts['longer']}, and complete where it was not without them on "
             f"{counts['rescued']}.", "",
             "| field | N | with CAPF: complete | ratio | wall s | strategy | CAPF ran "
             "| without: complete | ratio | wall s | strategy |",
             "|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
