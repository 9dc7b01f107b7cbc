"""Reproduce the paper's Table 1 (and Figs. 8-9) on the bundled test batches.

    python analysis/reproduce_paper.py [--workers 2] [--t-max 600]

Runs APF and CAPF on the 12 bundled MOONS fields (scenarios/moons-batch*.json)
with the paper's parameters (lambda1 = 1, lambda2 = 0.05, lambda3 = 0.03, 0.04 on
the two largest fields of each batch; they are in the scenario files), in two
forms:

- ``paper``: the paper's field as written (tip-to-tip repulsion, tip-space
  attraction, pure quadratic, plain joint-gradient control law), with the
  repulsion's sign corrected;
- ``planner``: the planner's default field (capsule repulsion, joint-space Huber
  attraction, preconditioned control law).

Writes analysis/results/paper_table.md (the paper's layout, ours beside the
paper's), paper_runs.csv and paper_batch{1,2}.png. "Convergence time" is, as far
as we can read the paper, the simulated time at which the last positioner that
converged did so.
"""
from __future__ import annotations

import argparse
import csv
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from provenance import provenance

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "analysis" / "results"
BATCHES = {1: (52, 106, 234, 449, 730, 980), 2: (54, 114, 250, 481, 773, 1006)}
# The paper's Table 1 (converged positioners, convergence time in s).
PAPER = {
    ("apf", 1): ((50, 90, 196, 382, 621, 844), (14.8, 36.3, 89.7, 173.2, 317.6, 386.9)),
    ("capf", 1): ((52, 106, 234, 449, 730, 980), (16.7, 49.3, 96.1, 199.8, 359.4, 503.5)),
    ("apf", 2): ((52, 105, 228, 434, 675, 889), (13.9, 31.3, 85.1, 171.2, 267.0, 364.6)),
    # The paper prints 473 for the 773-positioner CAPF field of batch 2, below its
    # APF figure, in a table that claims completeness: almost surely a typo for 773.
    ("capf", 2): ((54, 114, 250, 481, 473, 1006), (14.7, 41.8, 99.7, 194.0, 303.6, 547.9)),
}
FORMS = ("paper", "planner")


def run_one(job: tuple[int, int, str, str, float]) -> dict[str, object]:
    from planner import load_scenario
    from planner.pipeline.rollout import rollout
    from planner.potential.apf import FieldSettings
    from planner.potential.rollout import RolloutSettings

    batch, n, field, form, t_max = job
    s = load_scenario(ROOT / "scenarios" / f"moons-batch{batch}-{n:04d}.json")
    if form == "paper":
        fs = FieldSettings.from_parameters(s.parameters, field=field, repulsion="tip",
                                           attraction="tip", capture_fraction=None)
        st = RolloutSettings(control="gradient", t_max_s=t_max)
    else:
        fs = FieldSettings.from_parameters(s.parameters, field=field)
        st = RolloutSettings(t_max_s=t_max)
    r = rollout(s, fs, st)
    conv_t = r.converged_time[r.converged]
    return {"batch": batch, "n": n, "field": field, "form": form, "status": r.status.value,
            "converged": r.n_converged, "targets": r.n_targeted,
            "convergence_time_s": float(conv_t.max()) if conv_t.size else 0.0,
            "stop_time_s": float(r.times[-1]), "lambda3": fs.lambda3,
            "min_clearance_mm": float(r.min_clearance.min()), "yields": int(r.yields.sum()),
            "wall_time_s": r.wall_time_s}


def table(rows: list[dict], form: str) -> list[str]:
    by = {(r["batch"], r["n"], r["field"]): r for r in rows if r["form"] == form}
    cols = [(b, n) for b in (1, 2) for n in BATCHES[b]]
    out = ["| | | " + " | ".join(f"B{b} {n}" for b, n in cols) + " |",
           "|---|---|" + "---|" * len(cols)]
    for label, key, fmt in (("Converged positioners (ours / paper)", "converged", "{}"),
                            ("Convergence time s (ours / paper)", "convergence_time_s",
                             "{:.1f}")):
        for field in ("apf", "capf"):
            cells = []
            for b, n in cols:
                ours = by[(b, n, field)][key]
                pcol = BATCHES[b].index(n)
                paper = PAPER[(field, b)][0 if key == "converged" else 1][pcol]
                cells.append(f"{fmt.format(ours)} / {fmt.format(paper)}")
            out.append(f"| {label} | {field.upper()} | " + " | ".join(cells) + " |")
    out.append("| CAPF converged % | | " + " | ".join(
        f"{100 * by[(b, n, 'capf')]['converged'] / n:.0f}" for b, n in cols) + " |")
    out.append("| APF converged % | | " + " | ".join(
        f"{100 * by[(b, n, 'apf')]['converged'] / n:.0f}" for b, n in cols) + " |")
    out.append("| lambda3 (CAPF) | | " + " | ".join(
        f"{by[(b, n, 'capf')]['lambda3']:g}" for b, n in cols) + " |")
    return out


def plot(rows: list[dict], batch: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = BATCHES[batch]
    x = np.arange(len(sizes))
    fig, (ax_c, ax_t) = plt.subplots(1, 2, figsize=(13, 4.8))
    width = 0.2
    styles = {("apf", "paper"): ("tab:blue", -1.5), ("capf", "paper"): ("tab:orange", -0.5),
              ("apf", "planner"): ("tab:cyan", 0.5), ("capf", "planner"): ("tab:red", 1.5)}
    for (field, form), (colour, off) in styles.items():
        sel = {r["n"]: r for r in rows if r["batch"] == batch and r["field"] == field
               and r["form"] == form}
        ax_c.bar(x + off * width, [100 * sel[n]["converged"] / n for n in sizes], width,
                 color=colour, label=f"ours: {field.upper()}, {form} form")
        ax_t.bar(x + off * width, [sel[n]["convergence_time_s"] for n in sizes], width,
                 color=colour, label=f"ours: {field.upper()}, {form} form")
    for field, marker in (("apf", "v"), ("capf", "^")):
        conv, times = PAPER[(field, batch)]
        ax_c.plot(x, [100 * c / n for c, n in zip(conv, sizes, strict=True)], marker, color="k",
                  ls="none", label=f"paper: {field.upper()}")
        ax_t.plot(x, times, marker, color="k", ls="none", label=f"paper: {field.upper()}")
    for ax, title, unit in ((ax_c, "(a) convergence rate", "converged positioners %"),
                            (ax_t, "(b) convergence time", "simulated time s")):
        ax.set_xticks(x, [str(n) for n in sizes])
        ax.set_xlabel("positioners")
        ax.set_ylabel(unit)
        ax.set_title(f"Test batch {batch}: {title}")
    ax_c.set_ylim(0, 130)
    ax_c.legend(fontsize=7, loc="upper center", ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--t-max", type=float, default=600.0, help="simulated budget per run, s")
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw the plots from results/paper_runs.csv")
    args = ap.parse_args()
    if args.plot_only:
        with open(OUT / "paper_runs.csv") as fh:
            rows = [{k: (int(v) if k in ("batch", "n", "converged") else
                         float(v) if k == "convergence_time_s" else v) for k, v in r.items()}
                    for r in csv.DictReader(fh)]
        for b in BATCHES:
            plot(rows, b, OUT / f"paper_batch{b}.png")
        return 0
    jobs = [(b, n, field, form, args.t_max) for form in FORMS for field in ("apf", "capf")
            for b, sizes in BATCHES.items() for n in sizes]
    jobs.sort(key=lambda j: -j[1])  # largest first keeps both workers busy
    with ProcessPoolExecutor(args.workers) as pool:
        rows = []
        for row in pool.map(run_one, jobs):
            rows.append(row)
            print(f"batch {row['batch']} N={row['n']:>4} {row['field']:>4} {row['form']:>7}: "
                  f"{row['converged']}/{row['targets']} t={row['convergence_time_s']:.1f} s "
                  f"({row['status']}, wall {row['wall_time_s']:.1f} s)", flush=True)
    rows.sort(key=lambda r: (r["form"], r["field"], r["batch"], r["n"]))
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "paper_runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [provenance("reproduce_paper.py", sys.argv[1:]),
             "# Reproduction of the paper's Table 1", "",
             "Raw runs in `paper_runs.csv`; discussion in `analysis/paper_reproduction.md`.",
             "", "Each cell: ours / the paper's. B1, B2: test batch 1, 2.", ""]
    for form, title in (("paper", "Paper form (tip repulsion, tip attraction, gradient law)"),
                        ("planner", "Planner form (capsule repulsion, joint Huber attraction, "
                                    "preconditioned law)")):
        lines += [f"## {title}", ""] + table(rows, form) + [""]
    (OUT / "paper_table.md").write_text("\n".join(lines))
    for b in BATCHES:
        plot(rows, b, OUT / f"paper_batch{b}.png")
    print(f"wrote {OUT / 'paper_table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
