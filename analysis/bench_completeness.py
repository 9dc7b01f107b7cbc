"""Benchmark the completeness pre-check: assembly and solve on large fields.

    python analysis/bench_completeness.py [--sizes 1000 10000] [--preset sdss5 moons]

Times the stages separately (neighbour graph + check, field, assembly, global
sparse LU solve + per-neighbourhood local solves) for both repulsion variants.
Writes analysis/results/bench_completeness.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from provenance import provenance

from planner import check, generate
from planner.feasibility.completeness import build_system, solve_system
from planner.model.generate import GenerateSettings
from planner.model.neighbours import neighbour_graph
from planner.potential.apf import FieldSettings, build_field

OUT = Path(__file__).resolve().parent / "results" / "bench_completeness.md"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--presets", nargs="+", default=["sdss5", "moons"])
    args = ap.parse_args()
    header = ("| preset | N | repulsion | unknowns | nnz | check s | field s | assemble s | "
              "solve s | total s | incomplete neighbourhoods |")
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|---|"]
    print(header)
    for preset in args.presets:
        for n in args.sizes:
            s = generate(GenerateSettings(preset=preset, n=n, seed=3, start="random"))
            for kind in ("capsule", "tip"):
                t0 = time.perf_counter()
                graph = neighbour_graph(s.positioners, s.fiducials)
                checked = check(s, graph)
                t1 = time.perf_counter()
                fld = build_field(s.positioners, graph, checked.end_pose,
                                  FieldSettings(repulsion=kind))
                t2 = time.perf_counter()
                system = build_system(fld)
                t3 = time.perf_counter()
                result = solve_system(system, s.positioners.ids)
                t4 = time.perf_counter()
                row = (f"| {preset} | {n} | {kind} | {2 * n} | {system.matrix.nnz} | "
                       f"{t1 - t0:.3f} | {t2 - t1:.3f} | {t3 - t2:.3f} | {t4 - t3:.3f} | "
                       f"{t4 - t0:.3f} | {len(result.incomplete)} |")
                lines.append(row)
                print(row, flush=True)
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(provenance("bench_completeness.py", sys.argv[1:])
                   + "\n# Completeness pre-check benchmark\n\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
