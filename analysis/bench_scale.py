"""Scaling benchmark: `planner plan` on generated fields of growing size.

    python analysis/bench_scale.py [--presets sdss5 moons nextgen] [--sizes 250 500 ...]
                                   [--nextgen-sizes 26000] [--seeds 1] [--timeout S]
                                   [--max-size PRESET=N ...]
                                   [--out analysis/results/bench_scale.md]

Per preset and size it generates a field (folded start, a target for every
robot), runs ``planner plan FIELD --out DIR --json`` in a fresh process (so that
peak memory is the plan's own: the largest resident set of the process and its
lattice workers), verifies the written table with ``planner verify``, and
records completeness, wall time per stage, peak memory, makespan, lower bound
and their ratio, min clearance and knots written. A field that exceeds
``--timeout`` is recorded as ``timeout``. Writes a CSV and a Markdown table,
prints the fitted exponent of wall time against N (least squares in log-log over
the complete fields of 1,000 positioners and more, per preset, and over all
sizes when fewer than two are that large), and plots wall time against N
(log-log) beside the table.
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from provenance import provenance

ROOT = Path(__file__).resolve().parent.parent
COLUMNS = ("preset", "n", "seed", "status", "reached", "targets", "strategy", "wall_s",
           "check_s", "schedule_s", "verify_s", "peak_mib", "makespan_s", "lower_bound_s",
           "ratio", "min_clearance_mm", "knots", "verified")
#: Sizes at or above which the scaling exponent is fitted.
FIT_FROM = 1000

#: Run in the child: plan, then report the peak resident set of it and its workers.
_CHILD = """
import json, resource, sys
from planner.cli import main
code = main(sys.argv[1:])
peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
print(json.dumps({"exit": code, "peak_kib": peak}), file=sys.stderr)
"""


def run_field(preset: str, n: int, seed: int, timeout_s: float, work: Path) -> dict:
    field = work / f"{preset}-{n}-s{seed}.json"
    out = work / f"plan-{preset}-{n}-s{seed}"
    subprocess.run([sys.executable, "-m", "planner", "scenario", "generate", "--preset",
                    preset, "--n", str(n), "--seed", str(seed), "-o", str(field), "-q"],
                   check=True)
    row: dict[str, object] = {"preset": preset, "n": n, "seed": seed}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", _CHILD, "plan", str(field), "--out",
                               str(out), "--json"], capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        row.update(status="timeout", wall_s=round(time.perf_counter() - t0, 1))
        return row
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    tail = json.loads(proc.stderr.strip().splitlines()[-1])
    row["peak_mib"] = round(tail["peak_kib"] / 1024, 1)
    report = json.loads(proc.stdout)
    timings = report["timings_s"]
    row.update(status=report["status"], reached=report["reached"], targets=report["targets"],
               strategy=report["strategy"] or "-",
               check_s=round(timings.get("check", float("nan")), 2),
               schedule_s=round(sum(v for k, v in timings.items()
                                    if k in ("scheduled", "scheduled-slack", "staged")), 2),
               verify_s=round(sum(v for k, v in timings.items() if k.startswith("verify")), 2),
               makespan_s=report["makespan_s"], lower_bound_s=report["lower_bound_s"],
               ratio=report["makespan_over_bound"], min_clearance_mm=report["min_clearance_mm"],
               knots=report["knots"])
    if (out / "commands.csv").exists():
        v = subprocess.run([sys.executable, "-m", "planner", "verify", str(field),
                            str(out / "commands.csv"), "-q"])
        row["verified"] = v.returncode == 0
    return row


def fit_exponent(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """Per preset: the slope of log(wall time) against log(N), and the sizes fitted."""
    fits = {}
    for preset in sorted({r["preset"] for r in rows}):
        done = [r for r in rows if r["preset"] == preset and r["status"] == "complete"]
        big = [r for r in done if r["n"] >= FIT_FROM]
        use = big if len({r["n"] for r in big}) >= 2 else done
        if len({r["n"] for r in use}) >= 2:     # (several seeds of one size fit nothing)
            n = np.log([r["n"] for r in use])
            t = np.log([r["wall_s"] for r in use])
            fits[preset] = (float(np.polyfit(n, t, 1)[0]),
                            f"N {min(r['n'] for r in use)}-{max(r['n'] for r in use)}")
    return fits


def write_results(rows: list[dict], out: Path) -> None:
    """The table as ``out`` with the suffix .md (markdown, with the fitted
    exponents), .csv and .png (the log-log plot), whatever suffix ``out`` has."""
    out = out.with_suffix(".md")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, restval="")
        w.writeheader()
        w.writerows(rows)
    fits = fit_exponent(rows)
    lines = [provenance("bench_scale.py", sys.argv[1:]), "# Scaling benchmark", "",
             "Folded start, a target for every robot; wall time of the whole "
             "`planner plan` process; peak memory of it and its lattice workers.", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in COLUMNS) + " |" for r in rows]
    lines.append("")
    for preset, (slope, span) in fits.items():
        lines.append(f"Fitted wall-time exponent, {preset} ({span}): {slope:.2f}")
    out.write_text("\n".join(lines) + "\n")
    _plot(rows, out.with_suffix(".png"))


def _plot(rows: list[dict], path: Path) -> None:
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return
    fig = Figure(figsize=(6, 4.5), dpi=100)
    ax = fig.subplots()
    for preset in sorted({r["preset"] for r in rows}):
        done = [r for r in rows if r["preset"] == preset and r["status"] == "complete"]
        if done:
            ax.loglog([r["n"] for r in done], [r["wall_s"] for r in done], "o-", label=preset)
    n = np.array([200, 30000])
    ax.loglog(n, n / n[0] * 5.0, ":", color="0.5", label="linear")
    ax.set_xlabel("positioners N")
    ax.set_ylabel("planner plan wall time (s)")
    ax.legend()
    fig.savefig(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="*", default=None,
                    help="presets run at --sizes (default: sdss5 moons)")
    ap.add_argument("--sizes", nargs="*", type=int, default=[250, 500, 1000, 2500, 5000, 10000])
    ap.add_argument("--nextgen-sizes", nargs="*", type=int, default=None,
                    help="sizes of the nextgen fields (default: 26000 when --presets is "
                         "not given, none when it is)")
    ap.add_argument("--seeds", nargs="*", type=int, default=[1])
    ap.add_argument("--timeout", type=float, default=1800.0, help="per field, s")
    ap.add_argument("--max-size", nargs="*", default=[], metavar="PRESET=N",
                    help="skip the sizes above N for that preset")
    ap.add_argument("--out", default=str(ROOT / "analysis/results/bench_scale.md"))
    args = ap.parse_args(argv)
    try:
        cap = {p: int(n) for p, n in (item.split("=") for item in args.max_size)}
    except ValueError:
        ap.error(f"--max-size takes PRESET=N, got {args.max_size}")
    presets = ["sdss5", "moons"] if args.presets is None else args.presets
    nextgen = args.nextgen_sizes if args.nextgen_sizes is not None else (
        [26000] if args.presets is None else [])
    jobs = [(p, n, s) for p in presets for n in args.sizes for s in args.seeds
            if n <= cap.get(p, n)]
    jobs += [("nextgen", n, s) for n in nextgen for s in args.seeds]
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as work:
        for preset, n, seed in jobs:
            row = run_field(preset, n, seed, args.timeout, Path(work))
            rows.append(row)
            print(" ".join(f"{c}={row.get(c, '')}" for c in COLUMNS), flush=True)
            write_results(rows, Path(args.out))    # after every field: partial runs count
    for preset, (slope, span) in fit_exponent(rows).items():
        print(f"fitted wall-time exponent, {preset} ({span}): {slope:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
