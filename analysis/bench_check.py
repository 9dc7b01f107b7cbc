"""Benchmark `planner check`: generate fields, time loading and checking.

    python analysis/bench_check.py [--sizes 1000 10000] [--presets sdss5 moons] [--repeat 3]

Prints one row per field: generation, load (JSON parse + validation), neighbour
graph + check, and the whole `planner check` command as a user runs it.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner import check, generate, load_scenario, write_scenario
from planner.model.generate import GenerateSettings
from planner.model.neighbours import neighbour_graph


def best_of(repeat: int, fn, *args, **kwargs) -> float:
    """Shortest wall time (s) of ``repeat`` calls of fn(*args, **kwargs)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--presets", nargs="+", default=["sdss5", "moons", "nextgen"])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{'preset':<8} {'N':>6} {'generate s':>10} {'load s':>8} {'check s':>8} "
          f"{'cli s':>7} {'pairs':>7} {'feasible':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for preset in args.presets:
            for n in args.sizes:
                path = Path(tmp) / f"{preset}-{n}.json"
                t0 = time.perf_counter()
                scenario = generate(GenerateSettings(preset=preset, n=n, seed=1, start="random"))
                t_gen = time.perf_counter() - t0
                write_scenario(scenario, path)
                t_load = best_of(args.repeat, load_scenario, path)
                s = load_scenario(path)
                result = check(s)
                t_check = best_of(args.repeat, check, s)
                t_cli = best_of(args.repeat, subprocess.run,
                                [sys.executable, "-m", "planner.cli", "check", str(path), "-q"],
                                check=True)
                pairs = len(neighbour_graph(s.positioners).pairs)
                print(f"{preset:<8} {n:>6} {t_gen:>10.3f} {t_load:>8.3f} {t_check:>8.3f} "
                      f"{t_cli:>7.3f} {pairs:>7} {str(result.feasible):>8}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
