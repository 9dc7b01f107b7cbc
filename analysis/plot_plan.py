"""Plots of one plan: clearance over time and per-positioner motion time.

    python analysis/plot_plan.py SCENARIO PLAN_DIR [--out analysis/results]

Writes ``<name>_clearance.png`` (the field's smallest capsule clearance over time,
and how many neighbour pairs are within 0.5 / 1 mm) and ``<name>_motion.png``
(each positioner's motion interval, sorted by finish, against its own
time-optimal move and the makespan), and prints the figures behind them.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from planner import load_scenario, read_commands
from planner.model.motion import lower_bound_s, min_durations
from planner.viz.plot import clearance_over_time, motion_times

ROOT = Path(__file__).resolve().parent.parent


def clearance_figure(name: str, times: np.ndarray, least: np.ndarray, pairs: np.ndarray) -> Figure:
    fig = Figure(figsize=(8, 5), dpi=100)
    ax, count = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    ax.plot(times, least, color="k", linewidth=0.8)
    k = int(np.argmin(least))
    ax.plot(times[k], least[k], "v", color="#d62728", label=f"closest {least[k]:.3f} mm "
            f"at t = {times[k]:.2f} s")
    ax.set_ylabel("min clearance (mm)")
    ax.legend(fontsize=8)
    ax.set_title(f"{name}: capsule clearance over time")
    for mm, colour in ((0.5, "#d62728"), (1.0, "#ff7f0e")):
        count.plot(times, (pairs < mm).sum(axis=1), color=colour, linewidth=0.8,
                   label=f"pairs within {mm:g} mm")
    count.set_xlabel("t (s)")
    count.set_ylabel("pairs")
    count.legend(fontsize=8)
    return fig


def motion_figure(name: str, first: np.ndarray, last: np.ndarray, optimal: np.ndarray,
                  makespan: float, bound: float) -> Figure:
    fig = Figure(figsize=(8, 5), dpi=100)
    ax = fig.subplots()
    moved = np.flatnonzero(~np.isnan(first))
    order = moved[np.argsort(last[moved])]
    rank = np.arange(len(order))
    ax.hlines(rank, first[order], last[order], color="#1f77b4", linewidth=0.8,
              label="moving (first to last knot change)")
    ax.plot(optimal[order], rank, ".", color="#ff7f0e", markersize=2,
            label="own time-optimal move")
    ax.axvline(makespan, color="k", linewidth=0.8, label=f"makespan {makespan:.2f} s")
    ax.axvline(bound, color="k", linestyle="--", linewidth=0.8,
               label=f"lower bound {bound:.2f} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("positioners, by finish")
    ax.set_title(f"{name}: motion per positioner")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("plan_dir")
    ap.add_argument("--out", default=str(ROOT / "analysis" / "results"))
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    table = read_commands(Path(args.plan_dir) / "commands.csv")
    times = np.linspace(0.0, table.makespan_s, 1000)
    least, pairs = clearance_over_time(scenario, table, times)
    first, last = motion_times(scenario, table)
    end = table.end_pose(scenario.positioners.ids)
    optimal = min_durations(scenario.positioners, scenario.start, end)
    bound = lower_bound_s(scenario.positioners, scenario.start, end)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clearance_figure(scenario.name, times, least, pairs).savefig(out / f"{scenario.name}_clearance.png")
    motion_figure(scenario.name, first, last, optimal, table.makespan_s, bound).savefig(
        out / f"{scenario.name}_motion.png")
    moving = last - first
    print(f"{scenario.name}: closest {least.min():.3f} mm at t = {times[np.argmin(least)]:.2f} s; "
          f"time with a pair within 0.5 mm {np.mean((pairs < 0.5).any(axis=1)) * table.makespan_s:.2f} s "
          f"of {table.makespan_s:.2f} s; motion per positioner median {np.nanmedian(moving):.2f} s, "
          f"max {np.nanmax(moving):.2f} s (own optimal: median {np.median(optimal):.2f} s, "
          f"max {bound:.2f} s) -> {out}")


if __name__ == "__main__":
    main()
