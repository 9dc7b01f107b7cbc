"""How well does the completeness equation predict what CAPF rollouts do?

    python analysis/prediction_quality.py [--workers 2] [--seeds 35] [--isolation-fields 30]

Fields: the 12 bundled MOONS batches, plus generated fields (presets moons,
sdss5, pfs; N = 40 and 80; random starts, a target for every positioner; seeds
0..SEEDS-1): 6 x SEEDS fields. On each: the pre-check's prediction (CAPF, capsule
repulsion, the scenario's lambdas, tolerance 0.1 mm) against a CAPF rollout with
the same field (120 s budget; 300 s for the bundled batches).

- Per neighbourhood (a positioner and its adjacent ones, with at least one
  target): predicted incomplete vs actually incomplete (a targeted member did not
  converge). "Positive" = incomplete.
- Per field: predicted complete (no incomplete neighbourhood) vs actually complete.
- The paper's Sec. 4 claim, "every neighbourhood locally complete implies the
  field complete", on the first ``--isolation-fields`` generated fields with
  N = 40: each neighbourhood rolled out alone (its members only, 60 s budget),
  then compared with the whole field's rollout.

Writes analysis/results/prediction_quality.md and prediction_runs.csv.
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
PRESETS = ("moons", "sdss5", "pfs")
#: Simulated budget (s) of each isolated-neighbourhood rollout.
ISOLATION_T_MAX_S = 60.0
SIZES = (40, 80)


def load_field(spec: tuple):
    from planner import generate, load_scenario
    from planner.model.generate import GenerateSettings

    kind, a, b, c = spec
    if kind == "bundled":
        return load_scenario(ROOT / "scenarios" / a)
    return generate(GenerateSettings(preset=a, n=b, seed=c, start="random"))


def evaluate_field(job: tuple) -> dict:
    from planner.feasibility.completeness import predict
    from planner.pipeline.rollout import rollout
    from planner.potential.apf import FieldSettings
    from planner.potential.rollout import RolloutSettings

    spec, t_max, isolation = job
    s = load_field(spec)
    fs = FieldSettings.from_parameters(s.parameters, field="capf", repulsion="capsule")
    pred = predict(s, fs)
    r = rollout(s, fs, RolloutSettings(t_max_s=t_max))
    ids = s.positioners.ids
    row_of = {int(p): i for i, p in enumerate(ids)}
    bad = {h.centre for h in pred.incomplete}
    hoods = []
    for h in pred.neighbourhoods:
        members = np.array([row_of[m] for m in h.members])
        targeted = members[r.targeted[members]]
        if not targeted.size:
            continue
        actual_bad = not r.converged[targeted].all()
        hoods.append((h.centre, h.centre in bad, actual_bad, members))
    out = {"spec": spec, "n": s.n, "predicted_complete": pred.complete,
           "actual_complete": bool(r.converged[r.targeted].all()),
           "converged": r.n_converged, "targets": r.n_targeted,
           "hoods": [(bool(p), bool(a)) for _, p, a, _ in hoods],
           "local_predicted_complete": all(h.local_displacement_mm <= pred.tolerance_mm
                                           and h.stable for h in pred.neighbourhoods)}
    if isolation:
        local_ok = []
        for _, _, _, members in hoods:
            sub = s.subset(np.sort(members))
            rs = rollout(sub, fs, RolloutSettings(t_max_s=ISOLATION_T_MAX_S))
            local_ok.append(bool(rs.converged[rs.targeted].all()))
        out["all_locally_complete"] = all(local_ok)
        out["locally_complete_share"] = float(np.mean(local_ok))
    return out


def confusion(pairs: list[tuple[bool, bool]]) -> dict[str, float]:
    p = np.array([x for x, _ in pairs], bool)
    a = np.array([y for _, y in pairs], bool)
    tp, fp = int((p & a).sum()), int((p & ~a).sum())
    fn, tn = int((~p & a).sum()), int((~p & ~a).sum())
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn,
            "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "recall": tp / (tp + fn) if tp + fn else float("nan"),
            "accuracy": (tp + tn) / max(len(p), 1)}


def fmt_confusion(title: str, c: dict[str, float]) -> list[str]:
    return [f"### {title}", "",
            "| | actually incomplete | actually complete |", "|---|---|---|",
            f"| predicted incomplete | {c['tp']} (TP) | {c['fp']} (FP) |",
            f"| predicted complete | {c['fn']} (FN) | {c['tn']} (TN) |", "",
            f"Precision {c['precision']:.2f}, recall {c['recall']:.2f}, "
            f"accuracy {c['accuracy']:.2f} (positive = incomplete).", ""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=35)
    ap.add_argument("--isolation-fields", type=int, default=30)
    args = ap.parse_args()
    bundled = sorted(p.name for p in (ROOT / "scenarios").glob("moons-batch*.json"))
    jobs = [(("bundled", name, 0, 0), 300.0, False) for name in bundled]
    iso_left = args.isolation_fields
    for seed in range(args.seeds):
        for preset in PRESETS:
            for n in SIZES:
                iso = n == SIZES[0] and iso_left > 0
                iso_left -= iso
                jobs.append((("generated", preset, n, seed), 120.0, iso))
    with ProcessPoolExecutor(args.workers) as pool:
        results = []
        for k, res in enumerate(pool.map(evaluate_field, jobs, chunksize=2)):
            results.append(res)
            if k % 20 == 0:
                print(f"{k + 1}/{len(jobs)} fields", flush=True)
    groups = {"bundled batches": [r for r in results if r["spec"][0] == "bundled"],
              "generated fields": [r for r in results if r["spec"][0] == "generated"]}
    lines = [provenance("prediction_quality.py", sys.argv[1:]),
             "# Completeness equation vs CAPF rollouts", "", "Raw: `prediction_runs.csv`.", "",
             "Prediction: CAPF field, capsule repulsion, the scenario's lambdas, tolerance "
             "0.1 mm. Truth: a CAPF rollout with the same field and the priority layer.", ""]
    for name, rs in groups.items():
        hood_pairs = [pair for r in rs for pair in r["hoods"]]
        field_pairs = [(not r["predicted_complete"], not r["actual_complete"]) for r in rs]
        conv = sum(r["converged"] for r in rs) / max(sum(r["targets"] for r in rs), 1)
        lines += [f"## {name}: {len(rs)} fields, {len(hood_pairs)} neighbourhoods "
                  f"(rollouts converged {100 * conv:.1f} % of targets)", ""]
        lines += fmt_confusion("Per neighbourhood", confusion(hood_pairs))
        lines += fmt_confusion("Per field", confusion(field_pairs))
    iso = [r for r in results if "all_locally_complete" in r]
    premise = [r for r in iso if r["all_locally_complete"]]
    counter = [r for r in premise if not r["actual_complete"]]
    lines += ["## The paper's Sec. 4 claim", "",
              f"{len(iso)} generated fields of N = {SIZES[0]}; every neighbourhood rolled out "
              "alone (members only) and the whole field rolled out.", "",
              f"- Fields where every neighbourhood is locally complete: {len(premise)}",
              f"- ... of which the whole field is complete: {len(premise) - len(counter)}; "
              f"incomplete (counterexamples to the claim): {len(counter)}",
              f"- Mean share of locally complete neighbourhoods: "
              f"{np.mean([r['locally_complete_share'] for r in iso]):.2f}",
              f"- Fields predicted locally complete by the equation (every local solve "
              f"within tolerance and stable): "
              f"{sum(r['local_predicted_complete'] for r in iso)}; of those actually complete: "
              f"{sum(r['local_predicted_complete'] and r['actual_complete'] for r in iso)}", ""]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "prediction_quality.md").write_text("\n".join(lines))
    with open(OUT / "prediction_runs.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["kind", "name_or_preset", "n", "seed", "predicted_complete",
                    "actual_complete", "converged", "targets", "neighbourhoods",
                    "predicted_incomplete", "actually_incomplete", "all_locally_complete"])
        for r in results:
            k, a, b, c = r["spec"]
            w.writerow([k, a, r["n"], c, r["predicted_complete"], r["actual_complete"],
                        r["converged"], r["targets"], len(r["hoods"]),
                        sum(p for p, _ in r["hoods"]), sum(x for _, x in r["hoods"]),
                        r.get("all_locally_complete", "")])
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
