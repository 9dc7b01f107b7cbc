"""What each subcommand does: read its input, call the API, write its output whole,
print its summary. Every output path is claimed (checked) before any work starts."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..feasibility.check import CheckResult, check
from ..feasibility.completeness import CompletenessResult, predict
from ..feasibility.seek import SeekSettings, seek
from ..io.atomic import (
    atomic_dir,
    atomic_open,
    atomic_write_json,
    claim_output,
    json_text,
    write_files_whole,
)
from ..io.export import CommandTable, CommandTableError, read_commands
from ..io.formats import export_table
from ..io.jaeger import JaegerSettings, read_id_map, robot_ids
from ..io.manifest import file_sha256, read_manifest
from ..io.scenario_file import load_scenario, scenario_text, write_scenario
from ..model.errors import OutputError
from ..model.generate import GenerateSettings, generate
from ..model.motion import TimingSettings
from ..model.scenario import Scenario
from ..optimise.catchup_qp import CatchUpSettings
from ..pipeline.batch import BatchSettings, run_batch
from ..pipeline.chain import starting_from, to_fold
from ..pipeline.late_starts import LateStartSettings
from ..pipeline.night import plan_night, write_night
from ..pipeline.plan import plan
from ..pipeline.result import PlanStatus, write_plan
from ..pipeline.rollout import rollout_problem
from ..pipeline.settings import PlanSettings
from ..potential.apf import FieldSettings
from ..potential.rollout import RolloutSettings, rollout_report, run_rollout
from ..retime.shorten import ShortenSettings
from ..retime.simplify import SimplifySettings
from ..retime.warp import WarpSettings
from ..search.settings import ScheduleSettings
from ..skew import verify_skew
from ..verification import VerifyResult, for_jaeger, verify
from .parser import EXIT_INFEASIBLE, EXIT_NO_PLAN, EXIT_OK
from .progress import batch_progress, busy, compile_notice, stage_progress

#: Problems or neighbourhoods listed in a human-readable summary (--json lists all).
REPORT_LIMIT = 20


def _emit_json(doc: object) -> None:
    print(json_text(doc))


def _summary(args: argparse.Namespace, doc: dict[str, object], line: str) -> None:
    """Print ``doc`` as JSON with --json, else ``line`` unless --quiet."""
    if args.json:
        _emit_json(doc)
    elif not args.quiet:
        print(line)


def plan_settings(args: argparse.Namespace) -> PlanSettings:
    workers = getattr(args, "plan_workers", None)
    schedule = (ScheduleSettings(seed=args.seed) if workers is None
                else ScheduleSettings(seed=args.seed, workers=workers))
    return PlanSettings(timing=TimingSettings(dt_s=args.dt),
                        schedule=schedule,
                        simplify=SimplifySettings(max_knots=args.max_knots,
                                                  tolerance_deg=args.tolerance),
                        warp=WarpSettings(active=not args.no_warp),
                        shorten=ShortenSettings(active=not args.no_shorten),
                        catch_up=CatchUpSettings(active=not args.no_catch_up,
                                                 qp_budget=args.catch_up_qps),
                        late_starts=LateStartSettings(skew_s=args.skew_s))


def _field_settings(args: argparse.Namespace, scenario: Scenario) -> FieldSettings:
    return FieldSettings.from_parameters(
        scenario.parameters, field=args.field, repulsion=args.repulsion,
        attraction=args.attraction, lambda1=args.lambda1, lambda2=args.lambda2,
        lambda3=args.lambda3, D=args.D, d=args.d)


def _print_completeness(result: CompletenessResult, out: Callable[[str], None]) -> None:
    bad = result.incomplete
    verdict = "complete" if result.complete else "INCOMPLETE"
    out(f"completeness equation: {verdict} predicted - {len(bad)} of "
        f"{len(result.neighbourhoods)} neighbourhoods incomplete, "
        f"{len(result.system.active)} repelling target pairs ({result.wall_time_s * 1000:.0f} ms)")
    for h in bad[:REPORT_LIMIT]:
        extra = "" if h.stable else ", unstable"
        out(f"  centre {h.centre:>6}  displacement {h.displacement_mm:.3f} mm "
            f"(local {h.local_displacement_mm:.3f}){extra}  members {list(h.members)}")
    if len(bad) > REPORT_LIMIT:
        out(f"  ... and {len(bad) - REPORT_LIMIT} more (--json lists all)")


def _print_check(result: CheckResult, out: Callable[[str], None]) -> None:
    verdict = "feasible" if result.feasible else "INFEASIBLE"
    out(f"{result.name}: {verdict} - {result.n_positioners} positioners, "
        f"{result.n_targets} targets, {len(result.problems)} problems "
        f"({result.wall_time_s * 1000:.0f} ms)")
    for p in result.problems[:REPORT_LIMIT]:
        out(f"  positioner {p.positioner:>6}  {p.kind:<18}  {p.detail}")
    if len(result.problems) > REPORT_LIMIT:
        out(f"  ... and {len(result.problems) - REPORT_LIMIT} more (--json lists all)")


def cmd_check(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    result = check(scenario)
    doc = result.to_json()
    prediction = None
    if args.completeness:
        prediction = predict(scenario, _field_settings(args, scenario), args.tol,
                             checked=result)
        doc["completeness"] = prediction.to_json()
    if args.json:
        _emit_json(doc)
    elif not args.quiet:
        _print_check(result, print)
        if prediction is not None:
            _print_completeness(prediction, print)
    return EXIT_OK if result.feasible else EXIT_INFEASIBLE


def cmd_generate(args: argparse.Namespace) -> int:
    out = claim_output(args.out, args.force)
    settings = GenerateSettings(preset=args.preset, n=args.n, seed=args.seed,
                                start=args.start, fill=args.fill, name=args.name,
                                vary=args.vary, fiducials=args.fiducials,
                                disabled=args.disabled)
    scenario = generate(settings)
    write_scenario(scenario, out)
    if not args.quiet:
        stuck = int(scenario.positioners.disabled.sum())
        print(f"wrote {out}: {scenario.n} positioners, {scenario.targets.m} targets"
              + (f", {stuck} disabled" if stuck else ""))
    return EXIT_OK


def cmd_rollout(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out = claim_output(args.out, args.force)
    fs = _field_settings(args, scenario)
    st = RolloutSettings(dt_s=args.dt, t_max_s=args.t_max, converge_tol_mm=args.tol,
                         priority_layer=not args.no_priority, control=args.control)
    with busy(args, f"{args.field.upper()} rollout"):
        result = run_rollout(rollout_problem(scenario, fs, st), st)
    report = rollout_report(scenario, result)
    with atomic_dir(out) as tmp:
        with atomic_open(tmp / "trajectories.npz", "wb") as fh:
            np.savez_compressed(fh, times_s=result.times, q_deg=result.q,
                                positioner_id=scenario.positioners.ids)
        atomic_write_json(tmp / "report.json", report)
    if args.json:
        _emit_json(report)
    elif not args.quiet:
        print(f"{scenario.name}: {args.field.upper()} rollout {result.status.value}: "
              f"{result.n_converged}/{result.n_targeted} converged, motion "
              f"{result.motion_time_s:.1f} s, min clearance {report['min_clearance_mm']:.3f} mm, "
              f"{result.wall_time_s:.2f} s wall -> {out}")
    return EXIT_OK if result.n_converged == result.n_targeted else EXIT_INFEASIBLE


def cmd_seek(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    out = claim_output(args.out, args.force)
    changes_path = out.with_suffix(".changes.json")
    claim_output(changes_path, args.force, flag="--out (its .changes.json)")
    checked = check(scenario)
    if not checked.feasible:
        print(f"planner: {scenario.name}: the assignment is infeasible; seeking needs a "
              "feasible one", file=sys.stderr)
        _print_check(checked, lambda line: print(line, file=sys.stderr))
        return EXIT_INFEASIBLE
    with busy(args, "seeking completeness"):
        result = seek(scenario, _field_settings(args, scenario),
                      SeekSettings(lambda3_max_fraction=args.lambda3_max,
                                   tolerance_mm=args.tol))
    doc = result.to_json()
    write_files_whole({out: scenario_text(result.scenario),
                       changes_path: json_text(doc)})
    if args.json:
        _emit_json(doc)
    elif not args.quiet:
        print(f"{scenario.name}: {doc['incomplete_before']} -> {doc['incomplete_after']} "
              f"neighbourhoods predicted incomplete; lambda3 {result.field_settings.lambda3:g}; "
              f"{len(result.changes)} changes -> {out}")
        for c in result.changes[:REPORT_LIMIT]:
            print(f"  {c.kind:<8} {list(c.positioners)}  {c.reason}")
        for h in result.after.incomplete[:REPORT_LIMIT]:
            print(f"  could not fix: centre {h.centre} members {list(h.members)} "
                  f"displacement {h.displacement_mm:.3f} mm")
    return EXIT_OK if result.complete else EXIT_INFEASIBLE


def _around(report: dict[str, object]) -> str:
    """``; around the fixed obstacles B s, xR`` where that bound is the larger."""
    static, straight = report["static_bound_s"], report["lower_bound_s"]
    if not isinstance(static, float) or not isinstance(straight, float) \
            or static <= straight + 1e-6:
        return ""
    return (f"; around the fixed obstacles {static:.2f} s, "
            f"{_ratio(report['makespan_over_static_bound'])}")


def _ratio(value: object) -> str:
    return "-" if value is None else f"x{value}"


def jaeger_settings(args: argparse.Namespace) -> JaegerSettings:
    """The jaeger export's settings from ``--t0`` and ``--id-map``."""
    return JaegerSettings(t0_s=args.t0, id_map=read_id_map(args.id_map) if args.id_map else {})


def cmd_plan(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.start_from:
        where = str(Path(args.start_from) / "commands.csv")
        scenario = starting_from(scenario, read_commands(where), where)
    if args.to == "fold":
        scenario = to_fold(scenario)
    out = claim_output(args.out, args.force)
    settings = plan_settings(args)
    jaeger = jaeger_settings(args)
    if "jaeger" in args.format:
        robot_ids(scenario.positioners.ids, jaeger.id_map)   # refused before planning
    compile_notice(args)
    with stage_progress(enabled=not (args.quiet or args.json)) as on_stage:
        result = plan(scenario, settings,
                      on_stage and (lambda name: on_stage(f"planning: {name}")))
    report = result.report(scenario)
    if result.table is None:
        print(f"planner: {scenario.name}: no verified plan; nothing written", file=sys.stderr)
        for a in result.attempts:
            print(f"  {a.strategy}: {a.detail}", file=sys.stderr)
        if args.json:
            _emit_json(report)
        return EXIT_NO_PLAN
    back = None
    if args.reverse:
        home = to_fold(starting_from(scenario, result.table, f"{scenario.name} (planned)"))
        with stage_progress(enabled=not (args.quiet or args.json)) as on_stage:
            back_result = plan(home, settings,
                               on_stage and (lambda name: on_stage(f"way back: {name}")))
        if back_result.table is None:
            print(f"planner: {scenario.name}: no verified plan of the way back to the fold; "
                  "nothing written", file=sys.stderr)
            return EXIT_NO_PLAN
        back = (back_result, home)
    write_plan(result, scenario, out, scenario_file=args.scenario, formats=tuple(args.format),
               force=args.force, jaeger=jaeger,
               embed_scenario=bool(args.start_from) or args.to == "fold", back=back)
    if args.json:
        _emit_json(report)
    elif not args.quiet:
        print(f"{scenario.name}: {result.status.value} ({result.strategy}), "
              f"{report['reached']}/{report['targets']} targets, makespan "
              f"{report['makespan_s']:.2f} s (bound {report['lower_bound_s']:.2f} s, "
              f"{_ratio(report['makespan_over_bound'])}{_around(report)}), min clearance "
              f"{report['min_clearance_mm']:.3f} mm, {result.timings_s['total']:.2f} s -> {out}")
        if result.simplified is not None:
            s = result.simplified
            print(f"  simplified: {s.knots_before} -> {s.knots_after} knots (at most "
                  f"{s.max_knots_after} per positioner), deviation {s.max_deviation_deg:.4f} "
                  f"deg, makespan {s.makespan_after_s - s.makespan_before_s:+.3f} s")
        for u in result.unreached[:REPORT_LIMIT]:
            print(f"  unreached {u.positioner}: {u.reason.value}: {u.detail}")
    return EXIT_OK if result.status is PlanStatus.COMPLETE else EXIT_INFEASIBLE


def cmd_batch(args: argparse.Namespace) -> int:
    settings = BatchSettings(plan=plan_settings(args), workers=args.workers,
                             scheduler=args.scheduler, resume=args.resume,
                             force=args.force, retries=args.retries,
                             cores_per_field=args.cores_per_field)
    with batch_progress(enabled=not (args.quiet or args.json)) as on_progress:
        result = run_batch(args.scenarios, args.out, settings, on_progress)
    if args.json:
        _emit_json({"complete": result.ok, "counts": result.counts,
                    "fields": [f.to_json() for f in result.fields]})
    elif not args.quiet:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(result.counts.items()))
        print(f"{len(result.fields)} fields in {result.wall_time_s:.1f} s: {counts} -> "
              f"{args.out}/summary.csv")
        for f in result.fields:
            if not f.ok:
                print(f"  {f.name}: {f.status}: {f.reason}")
    return EXIT_OK if result.ok else EXIT_INFEASIBLE


def cmd_night(args: argparse.Namespace) -> int:
    scenarios = [load_scenario(path) for path in args.scenarios]
    out = claim_output(args.out, args.force)
    compile_notice(args)
    with stage_progress(enabled=not (args.quiet or args.json)) as on_stage:
        night = plan_night(scenarios, plan_settings(args), compare=not args.no_compare,
                           on_stage=on_stage)
    write_night(night, out, args.scenarios, force=args.force)
    if args.json:
        _emit_json(night.to_json())
    elif not args.quiet:
        for leg in night.legs:
            saved = "" if leg.saved_s is None else (
                f", through the fold {sum(leg.via_fold_s or ()):.2f} s: saved "
                f"{leg.saved_s:.2f} s")
            print(f"{leg.name}: {leg.result.status.value}, makespan "
                  f"{leg.result.makespan_s:.2f} s{saved}")
        print(f"{len(night.legs)} of {night.fields} fields planned, motion "
              f"{night.motion_s:.2f} s, saved {night.saved_s:.2f} s -> {out}")
    if not night.planned:
        left = night.fields - len(night.legs) + 1
        print(f"planner: {night.legs[-1].name}: no verified plan; the night ends before it "
              f"({left} fields not planned)", file=sys.stderr)
        return EXIT_NO_PLAN
    complete = all(leg.result.status is PlanStatus.COMPLETE for leg in night.legs)
    return EXIT_OK if complete else EXIT_INFEASIBLE


class ExportRefused(Exception):
    """A table that may not be exported (changed since planning, or unverified)."""


def _export_scenario(args: argparse.Namespace, folder: Path) -> Path:
    """The scenario a plan folder's table is verified against before export."""
    manifest = read_manifest(folder)
    table_path = folder / "commands.csv"
    if not table_path.is_file():
        raise CommandTableError(str(table_path), None, "no such file (is PLAN_DIR a folder "
                                "written by planner plan?)")
    if args.scenario is not None:
        return Path(args.scenario)
    if manifest is None:
        raise OutputError(str(folder / "manifest.json"), "no manifest: pass --scenario FILE "
                          "to verify the table against before exporting it")
    if file_sha256(table_path) != manifest.table_sha256:
        raise ExportRefused(f"{table_path}: changed since it was planned (its sha256 differs "
                            "from the manifest's); pass --scenario FILE to export it once "
                            "it verifies against that scenario")
    if manifest.scenario_path is None or not Path(manifest.scenario_path).is_file():
        raise OutputError(str(folder / "manifest.json"), f"the scenario it names "
                          f"({manifest.scenario_path}) is not there: pass --scenario FILE")
    if file_sha256(manifest.scenario_path) != manifest.scenario_sha256:
        raise ExportRefused(f"{manifest.scenario_path}: changed since the table was planned "
                            "(its sha256 differs from the manifest's); pass --scenario FILE "
                            "to verify against it as it is now")
    return Path(manifest.scenario_path)


def cmd_export(args: argparse.Namespace) -> int:
    folder = Path(args.plan_dir)
    out = claim_output(args.out, args.force)
    try:
        scenario_path = _export_scenario(args, folder)
    except ExportRefused as exc:
        print(f"planner: export refused: {exc}; nothing written", file=sys.stderr)
        return EXIT_INFEASIBLE
    scenario = load_scenario(scenario_path)
    table = _plan_table(folder, scenario)
    with busy(args, f"verifying {table.n} positioners"):
        result = verify(scenario, table)
    if not result.ok:
        v = result.violations[0]
        print(f"planner: export refused: {folder / 'commands.csv'} fails verification "
              f"against {scenario_path} ({len(result.violations)} violations, first: {v.kind} "
              f"positioner {v.positioner} at t={v.t_s:.3f} s: {v.detail}); nothing written",
              file=sys.stderr)
        return EXIT_INFEASIBLE
    if args.format == "jaeger":
        jaeger = jaeger_settings(args)
        robot_ids(table.ids, jaeger.id_map)
        export_table(for_jaeger(scenario, table), "jaeger", out, jaeger)
    else:
        export_table(table, args.format, out)
    _summary(args, {"output": str(out), "format": args.format, "positioners": table.n,
                    "verification": result.to_json(limit=0)},
             f"{folder}: verified against {scenario_path}; {table.n} positioners, "
             f"{int(table.knot_counts.sum())} knots, makespan {table.makespan_s:.3f} s -> "
             f"{out} ({args.format})")
    return EXIT_OK


def _plan_table(folder: str | Path, scenario: Scenario) -> CommandTable:
    """The command table of a plan folder, which must hold exactly ``scenario``'s
    positioners."""
    path = Path(folder) / "commands.csv"
    table = read_commands(path)
    have = set(table.ids.tolist())
    want = set(scenario.positioners.ids.tolist())
    if have != want:
        extra, missing = sorted(have - want), sorted(want - have)
        raise CommandTableError(str(path), None,
                                f"not a plan of scenario {scenario.name!r}: {len(missing)} of "
                                f"its positioners missing (first {missing[:3]}), {len(extra)} "
                                f"unknown (first {extra[:3]})")
    return table


def _plan_report(folder: str | Path) -> dict[str, object]:
    import json

    path = Path(folder) / "report.json"
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(str(path), f"cannot read the report: {exc}") from exc
    return doc if isinstance(doc, dict) else {}


def cmd_plot(args: argparse.Namespace) -> int:
    from ..viz.plot import PlotSettings, image_format, plot_field

    scenario = load_scenario(args.scenario)
    image_format(args.out)
    out = claim_output(args.out, args.force)
    if args.plan:
        table, report = _plan_table(args.plan, scenario), _plan_report(args.plan)
        end = table.end_pose(scenario.positioners.ids)
        listed = report.get("unreached", [])
        unreached = {int(u["positioner"]): str(u["reason"])
                     for u in (listed if isinstance(listed, list) else [])}
        title = (f"{scenario.name}: {report.get('status', 'plan')}, "
                 f"{report.get('reached', '?')}/{report.get('targets', '?')} targets, makespan "
                 f"{table.makespan_s:.2f} s")
    else:
        checked = check(scenario)
        end = checked.end_pose
        unreached = {p.positioner: p.kind for p in checked.problems}
        title = (f"{scenario.name}: {'feasible' if checked.feasible else 'INFEASIBLE'}, "
                 f"{scenario.targets.m} targets, {len(checked.problems)} problems")
    plot_field(scenario, out, end, unreached, title, PlotSettings(dpi=args.dpi,
                                                                  label_ids=args.ids))
    _summary(args, {"output": str(out), "positioners": scenario.n,
                    "highlighted": len(unreached)},
             f"{scenario.name}: {scenario.n} positioners, {len(unreached)} highlighted -> {out}")
    return EXIT_OK


def cmd_animate(args: argparse.Namespace) -> int:
    from ..viz.plot import PlotSettings, animate_plan

    scenario = load_scenario(args.scenario)
    out = claim_output(args.out, args.force)
    table = _plan_table(args.plan, scenario)
    st = PlotSettings(animate_dpi=args.dpi, fps=args.fps, max_frames=args.frames,
                      warn_mm=args.warn)
    with busy(args, "animating"):
        frames = animate_plan(scenario, table, out, st)
    _summary(args, {"output": str(out), "frames": frames, "fps": args.fps,
                    "makespan_s": round(table.makespan_s, 6)},
             f"{scenario.name}: {frames} frames at {args.fps} fps over {table.makespan_s:.2f} s "
             f"-> {out}")
    return EXIT_OK


def _print_verify(args: argparse.Namespace, scenario: Scenario, result: VerifyResult,
                  doc: dict[str, object]) -> None:
    verdict = "verified" if result.ok else f"FAILED ({len(result.violations)} violations)"
    print(f"{scenario.name}: {args.commands}: {verdict}; makespan {result.makespan_s:.3f} s, "
          f"min clearance {result.min_clearance_mm:.3f} mm, targets reached "
          f"{doc['reached']}/{doc['targets']} ({result.wall_time_s:.2f} s)")
    for v in result.violations[:REPORT_LIMIT]:
        other = "" if v.other is None else f" / {v.other}"
        print(f"  {v.kind:<18} positioner {v.positioner}{other} at t={v.t_s:.3f} s: "
              f"{v.detail} ({v.value:.4f}, limit {v.limit:.4f})")


def cmd_verify(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    table = read_commands(args.commands)
    with busy(args, f"verifying {table.n} positioners"):
        result = verify(scenario, table)
    doc = result.to_json()
    skew = None
    if args.skew_s > 0 and result.ok:
        with busy(args, f"checking every lag up to {args.skew_s:g} s"):
            skew = verify_skew(scenario, table, args.skew_s)
        doc["skew"] = skew.to_json()
    if args.json:
        _emit_json(doc)
    elif not args.quiet:
        _print_verify(args, scenario, result, doc)
        if skew is not None:
            verdict = "robust" if skew.ok else "NOT robust"
            print(f"late starts up to {skew.skew_s:g} s: {verdict} ({len(skew.violations)} "
                  f"pairs touch; lowest clearance over every lag "
                  f"{skew.min_clearance_mm:.3f} mm)")
            for v in skew.violations[:REPORT_LIMIT]:
                print(f"  {v.positioner} and {v.other} touch when {v.other} starts "
                      f"{v.lag_s:+.3f} s after {v.positioner}")
    return EXIT_OK if result.ok and (skew is None or skew.ok) else EXIT_INFEASIBLE


RUNNERS: dict[str, Callable[[argparse.Namespace], int]] = {
    "check": cmd_check, "rollout": cmd_rollout, "seek": cmd_seek, "plan": cmd_plan,
    "export": cmd_export, "verify": cmd_verify, "batch": cmd_batch, "night": cmd_night,
    "plot": cmd_plot,
    "animate": cmd_animate, "generate": cmd_generate,
}
