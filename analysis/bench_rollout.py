"""Benchmark CAPF rollouts: wall time of a fixed 60 s of simulated motion.

    python analysis/bench_rollout.py [--sizes 250 1000 4000] [--preset moons] [--seconds 60]

Each field is generated (random collision-free starts, a target for every
positioner), then rolled out for exactly ``--seconds`` of simulated time at a
0.05 s step (no early stop), CAPF with capsule repulsion and the paper's lambdas.
Prints one row per size and the fitted exponent of wall time against N; writes
analysis/results/bench_rollout.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from provenance import provenance

from planner import generate
from planner.model.generate import GenerateSettings
from planner.pipeline.rollout import rollout_problem
from planner.potential.apf import FieldSettings
from planner.potential.rollout import RolloutSettings, run_rollout

OUT = Path(__file__).resolve().parent / "results" / "bench_rollout.md"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[250, 1000, 4000])
    ap.add_argument("--preset", default="moons")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--dt", type=float, default=0.05)
    args = ap.parse_args()
    rows = []
    header = (f"| preset | N | pairs | steps | wall s | ms/step | us/step/positioner | "
              f"converged at {args.seconds:g} s | min clearance mm |")
    print(header)
    print("|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        s = generate(GenerateSettings(preset=args.preset, n=n, seed=11, start="random"))
        fs = FieldSettings(field="capf", repulsion="capsule", lambda1=1.0, lambda2=0.05,
                           lambda3=0.03)
        st = RolloutSettings(dt_s=args.dt, t_max_s=args.seconds, stop_when_converged=False,
                             give_up_s=1e9)
        problem = rollout_problem(s, fs, st)
        r = run_rollout(problem, st)
        steps = len(r.times) - 1
        row = (args.preset, n, len(problem.field.pairs), steps, r.wall_time_s,
               1e3 * r.wall_time_s / steps, 1e6 * r.wall_time_s / steps / n,
               f"{r.n_converged}/{r.n_targeted}", float(r.min_clearance.min()))
        rows.append(row)
        print("| {} | {} | {} | {} | {:.2f} | {:.2f} | {:.2f} | {} | {:.3f} |".format(*row),
              flush=True)
    n = np.array([r[1] for r in rows], float)
    wall = np.array([r[4] for r in rows])
    slope = np.polyfit(np.log(n), np.log(wall), 1)[0] if len(rows) > 1 else float("nan")
    print(f"\nfitted exponent of wall time vs N: {slope:.2f}")
    OUT.parent.mkdir(exist_ok=True)
    lines = [provenance("bench_rollout.py", sys.argv[1:]),
             f"# CAPF rollout benchmark ({args.seconds:g} s simulated, dt {args.dt} s)", "",
             header,
             "|---|---|---|---|---|---|---|---|---|"]
    lines += ["| {} | {} | {} | {} | {:.2f} | {:.2f} | {:.2f} | {} | {:.3f} |".format(*r)
              for r in rows]
    lines += ["", f"Fitted exponent of wall time against N: {slope:.2f}", ""]
    OUT.write_text("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
