"""The ``planner`` command: a thin argparse layer over the Python API.

Exit codes: 0 success (feasible / complete), 1 infeasible or incomplete,
2 malformed input or bad flags, 3 no verified plan could be produced.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence

from . import __version__
from pathlib import Path

import numpy as np

from .batch import BatchProgress, BatchSettings, run_batch
from .atomic import atomic_open, atomic_write_json
from .check import CheckResult, check
from .completeness import DEFAULT_TOLERANCE_MM, CompletenessResult, predict
from .fields import ATTRACTIONS, FIELDS, REPULSIONS, FieldSettings
from .errors import OutputError, PlannerError
from .generate import PRESETS, GenerateSettings, generate
from .export import (FORMAT_FILES, FORMATS, CommandTable, CommandTableError, export_table,
                     read_commands)
from .plot import PlotSettings, animate_plan, plot_field
from .plan import PlanSettings, PlanStatus, plan, write_plan
from .rollout import CONTROLS, RolloutSettings, build_rollout, rollout_report, run_rollout
from .scenario import Scenario, load_scenario, write_scenario
from .schedule import ScheduleSettings
from .simplify import SimplifySettings
from .seek import SeekSettings, seek
from .timing import TimingSettings
from .verify import verify
from .shorten import ShortenSettings
from .catchup import CatchUpSettings
from .warp import WarpSettings

EXIT_OK, EXIT_INFEASIBLE, EXIT_INPUT, EXIT_NO_PLAN = 0, 1, 2, 3
#: Problems or neighbourhoods listed in a human-readable summary (--json lists all).
REPORT_LIMIT = 20

EPILOG = """exit codes:
  0  success: feasible, or the plan is complete and verified
  1  infeasible or incomplete (the report says which positioners and why)
  2  malformed input or bad flags (one-line message, nothing written)
  3  no verified plan could be produced (nothing written)

units: mm, deg, s"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 already; keep one line
        self.exit(EXIT_INPUT, f"planner: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="planner", description="Trajectory planner for robotic fiber "
                "positioners (fiberpos-planner).", epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"fiberpos-planner {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    # The same flags after the subcommand; SUPPRESS keeps the top-level value otherwise.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="log more (-vv: debug)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="print nothing but errors")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = _scenario_command(sub, common, "check", "is the target assignment feasible?",
                          "Check start poses, reachability of every target within the joint "
                          "ranges, and end-pose collisions (positioners and fiducials).",
                          _run_check, "the result")
    c.add_argument("--completeness", action="store_true",
                   help="also predict, from the completeness equation, which neighbourhoods' "
                   "field equilibria sit off their targets")
    _field_flags(c)
    c.add_argument("--tol", type=float, default=DEFAULT_TOLERANCE_MM,
                   help="predicted displacement above which a neighbourhood is incomplete, mm "
                   f"(default {DEFAULT_TOLERANCE_MM})")

    r = _scenario_command(sub, common, "rollout", "run an APF/CAPF potential-field rollout",
                          "Simulate the potential field (with the priority layer) until every "
                          "positioner converges or the rollout stalls; write DIR/report.json "
                          "and DIR/trajectories.npz (times s, q deg).",
                          _run_rollout, "the report")
    r.add_argument("--out", required=True, help="output folder")
    _field_flags(r)
    r.add_argument("--control", choices=CONTROLS, default="preconditioned",
                   help="control law: field preconditioned by the goal metric (default) or "
                   "the plain joint gradient (the paper's)")
    r.add_argument("--dt", type=float, default=RolloutSettings.dt_s, help="time step, s")
    r.add_argument("--t-max", type=float, default=RolloutSettings.t_max_s,
                   help="simulated time budget, s")
    r.add_argument("--tol", type=float, default=RolloutSettings.converge_tol_mm,
                   help="convergence tolerance on the tip, mm")
    r.add_argument("--no-priority", action="store_true", help="disable the priority layer")

    k = _scenario_command(sub, common, "seek", "seek parameters/assignment predicted complete",
                          "Completeness seeking (paper Sec. 5.2): search lambda3, then IK-branch "
                          "flips and target swaps, until the completeness equation predicts "
                          "every neighbourhood complete. Writes the modified scenario to FILE "
                          "and what changed, and why, to FILE with suffix .changes.json. No "
                          "target is ever dropped.",
                          _run_seek, "the change list")
    k.add_argument("--out", required=True, help="modified scenario to write (JSON)")
    _field_flags(k)
    k.add_argument("--lambda3-max", type=float, default=SeekSettings.lambda3_max_fraction,
                   help="search lambda3 up to this fraction of lambda1 (default 0.5)")
    k.add_argument("--tol", type=float, default=DEFAULT_TOLERANCE_MM,
                   help="predicted displacement above which a neighbourhood is incomplete, mm")

    pl = _scenario_command(sub, common, "plan", "plan, verify and write a command table",
                           "Plan every positioner's motion from its start to its end pose, "
                           "verify the command table independently, and only then write "
                           "DIR/commands.csv and DIR/report.json. Exit 3 (nothing written) "
                           "when no strategy produces a verified plan.",
                          _run_plan, "the report")
    pl.add_argument("--out", required=True, help="output folder")
    _plan_flags(pl)
    pl.add_argument("--format", choices=FORMATS, action="append", default=[],
                    help="also write the table in this format (repeatable): jaeger -> "
                    "DIR/trajectory.json (SDSS-V: id -> {alpha, beta: [[deg, t_s], ...]})")

    ex = sub.add_parser("export", parents=[common], help="convert a plan's command table",
                        description="Write the verified command table of PLAN_DIR "
                        "(PLAN_DIR/commands.csv) in another format: csv (the interchange "
                        "table), jaeger (the SDSS-V trajectory document: each positioner "
                        "id -> {\"alpha\": [[deg, t_s], ...], \"beta\": [...]}) or parquet "
                        "(the table's columns typed, zstd-compressed; needs the parquet "
                        "extra, pyarrow). The knots are written exactly; the motion is the "
                        "table's. (Knot budgets: planner plan --max-knots / --tolerance, "
                        "which verify the simplified table.)",
                        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("plan_dir", metavar="PLAN_DIR", help="folder written by planner plan")
    ex.add_argument("--format", choices=FORMATS, required=True, help="output format")
    ex.add_argument("-o", "--output", required=True, help="file to write")
    ex.set_defaults(run=_run_export)

    ve = _scenario_command(sub, common, "verify", "verify a command table",
                           "Check a command table as the motors would run it (linear "
                           "interpolation between knots): start poses, joint ranges, "
                           "velocity and finite-difference acceleration limits, capsule "
                           "clearance along the whole motion (conservative continuous check) "
                           "and targets reached. Exit 0 verified, 1 violations, 2 malformed.",
                          _run_verify, "the result")
    ve.add_argument("commands", help="command table (commands.csv)")

    b = sub.add_parser("batch", parents=[common], help="plan many fields in parallel (Dask)",
                       description="Plan every SCENARIO on a dask.distributed cluster (a "
                       "local one by default), one task per field. Each field's verified "
                       "outputs go to DIR/<file stem>/ as `planner plan` writes them; "
                       "DIR/summary.csv and DIR/summary.json are updated as fields finish. "
                       "A malformed, infeasible or crashing field is recorded with its "
                       "reason and the batch goes on. Exit 0 when every field is complete "
                       "and verified, 1 when some are not (the summary says why). Needs "
                       "the batch extra: pip install 'fiberpos-planner[batch]'.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files (JSON)")
    b.add_argument("--out", required=True, help="output folder")
    where = b.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=int, default=BatchSettings.workers,
                       help=f"worker processes of the local cluster (default "
                       f"{BatchSettings.workers})")
    b.add_argument("--resume", action="store_true",
                   help="skip fields whose verified outputs already exist in DIR")
    b.add_argument("--retries", type=int, default=BatchSettings.retries,
                   help="re-runs of a field whose worker was lost (default 2)")
    _plan_flags(b)
    b.add_argument("--json", action="store_true", help="print the summary as JSON")
    b.set_defaults(run=_run_batch)

    po = _scenario_command(sub, common, "plot", "draw the field, or a plan's end poses (PNG)",
                           "Draw the focal plane: bases, patrol discs, start poses (grey), end "
                           "poses as beta-arm capsules to scale, targets, fiducials, and the "
                           "unreached positioners in colour with their reason. Without --plan "
                           "the end poses and problems are check's. Needs the plot extra.",
                           _run_plot, "what was drawn")
    po.add_argument("--plan", metavar="DIR", help="folder written by planner plan")
    po.add_argument("-o", "--output", required=True, help="image to write (.png)")
    po.add_argument("--dpi", type=int, default=PlotSettings.dpi, help="dots per inch")
    an = _scenario_command(sub, common, "animate", "animate a plan (GIF, or MP4 with ffmpeg)",
                           "Animate the motion of a plan's command table: capsules turn orange "
                           "where a pair comes within --warn mm and red on contact; a strip "
                           "below shows the field's minimum clearance over time, mm, with the "
                           "closest moment marked. Needs the plot extra.",
                           _run_animate, "what was drawn")
    an.add_argument("--plan", metavar="DIR", required=True, help="folder written by planner plan")
    an.add_argument("-o", "--output", required=True, help="animation to write (.gif or .mp4)")
    an.add_argument("--fps", type=int, default=PlotSettings.fps, help="frames per second")
    an.add_argument("--frames", type=int, default=PlotSettings.max_frames,
                    help=f"frames at most, spread over the makespan (default "
                    f"{PlotSettings.max_frames})")
    an.add_argument("--warn", type=float, default=PlotSettings.warn_mm,
                    help=f"clearance marked as critical, mm (default {PlotSettings.warn_mm})")
    an.add_argument("--dpi", type=int, default=PlotSettings.dpi, help="dots per inch")

    s = sub.add_parser("scenario", help="scenario tools")
    ssub = s.add_subparsers(dest="scenario_command", required=True, parser_class=_Parser)
    g = ssub.add_parser("generate", parents=[common], help="generate a hexagonal field with random targets",
                        description="Generate a round hexagonal field with collision-free "
                        "start poses and random feasible targets.")
    g.add_argument("--preset", required=True, choices=sorted(PRESETS),
                   help="robot model and pitch: " + "; ".join(
                       f"{k}: {v.description}" for k, v in PRESETS.items()))
    g.add_argument("--n", type=int, required=True, help="number of positioners")
    g.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    g.add_argument("--start", choices=("folded", "random"), default="folded",
                   help="start poses: folded (alpha min, beta max) or random collision-free")
    g.add_argument("--fill", type=float, default=1.0,
                   help="fraction of positioners given a target, in (0, 1] (default 1)")
    g.add_argument("--name", help="scenario name (default PRESET-N-sSEED)")
    g.add_argument("-o", "--output", required=True, help="file to write (JSON)")
    g.set_defaults(run=_run_generate)
    return p


def _scenario_command(sub, common: argparse.ArgumentParser, name: str, help_text: str,
                      description: str, run: Callable[[argparse.Namespace], int],
                      json_what: str) -> argparse.ArgumentParser:
    """A subcommand whose first argument is a scenario file, with ``--json``."""
    p = sub.add_parser(name, parents=[common], help=help_text, description=description,
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario file (fiberpos-scenario/1 JSON)")
    p.add_argument("--json", action="store_true", help=f"print {json_what} as JSON")
    p.set_defaults(run=run)
    return p


def _field_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--field", choices=FIELDS, default="capf", help="potential field (default capf)")
    p.add_argument("--repulsion", choices=REPULSIONS, default="capsule",
                   help="repulsion between beta-arm capsules (default) or fiber tips (the paper's)")
    p.add_argument("--attraction", choices=ATTRACTIONS, default="joint",
                   help="attractive term in joint space (default) or tip space (the paper's)")
    for name, unit in (("lambda1", ""), ("lambda2", ""), ("lambda3", ""), ("D", " mm"),
                       ("d", " mm")):
        p.add_argument(f"--{name}", type=float, help=f"override the scenario's {name}{unit}")


def _plan_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dt", type=float, default=TimingSettings.dt_s,
                   help=f"knot spacing of the direct and whole-field strategies, s (default "
                   f"{TimingSettings.dt_s}; the schedule keeps its "
                   f"{ScheduleSettings.dt_s} s grid)")
    p.add_argument("--seed", type=int, default=ScheduleSettings.seed,
                   help="seed of the schedule's random tie-breaks (default 0)")
    p.add_argument("--max-knots", type=int, metavar="N",
                   help="at most N knots per positioner: the verified table is simplified "
                   "(knots of the largest deviation kept first), verified again and "
                   "repaired, and nothing is written if it fails")
    p.add_argument("--no-warp", action="store_true",
                   help="keep the plan's one clock: no per-positioner retiming of a plan "
                   f"over {WarpSettings.min_ratio:g}x the lower bound")
    p.add_argument("--no-shorten", action="store_true",
                   help="retime the plan's own paths: no shortcuts before the retiming")
    p.add_argument("--no-catch-up", action="store_true",
                   help="keep the retimed plan: the positioners that end it last are not "
                   "re-timed around the others")
    p.add_argument("--catch-up-qps", type=int, default=CatchUpSettings.qp_budget, metavar="N",
                   help="QPs the catch-up may solve, at most (default "
                   f"{CatchUpSettings.qp_budget}; more: shorter motion, longer planning)")
    p.add_argument("--tolerance", type=float, metavar="DEG",
                   help="drop knots while the motion stays within DEG deg of the planned "
                   "one (with --max-knots: whichever binds first)")


def _plan_settings(args: argparse.Namespace) -> PlanSettings:
    return PlanSettings(timing=TimingSettings(dt_s=args.dt),
                        schedule=ScheduleSettings(seed=args.seed),
                        simplify=SimplifySettings(max_knots=args.max_knots,
                                                  tolerance_deg=args.tolerance),
                        warp=WarpSettings(active=not args.no_warp),
                        shorten=ShortenSettings(active=not args.no_shorten),
                        catch_up=CatchUpSettings(active=not args.no_catch_up,
                                                 qp_budget=args.catch_up_qps))


def _field_settings(args: argparse.Namespace, scenario: Scenario) -> FieldSettings:
    return FieldSettings.from_parameters(
        scenario.parameters, field=args.field, repulsion=args.repulsion,
        attraction=args.attraction, lambda1=args.lambda1, lambda2=args.lambda2,
        lambda3=args.lambda3, D=args.D, d=args.d)


def _print_completeness(result: CompletenessResult, out: Callable[[str], None]) -> None:
    bad = result.incomplete
    verdict = "complete" if result.complete else "INCOMPLETE"
    out(f"completeness equation: {verdict} predicted - {len(bad)} of "
        f"{len(result.neighbourhoods)} neighbourhoods above {result.tolerance_mm:g} mm, "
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


def _run_check(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    result = check(scenario)
    doc = result.to_json()
    prediction = None
    if args.completeness:
        fs = _field_settings(args, scenario)
        prediction = predict(scenario, fs, args.tol, checked=result)
        doc["completeness"] = prediction.to_json()
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        _print_check(result, print)
        if prediction is not None:
            _print_completeness(prediction, print)
    return EXIT_OK if result.feasible else EXIT_INFEASIBLE


def _run_generate(args: argparse.Namespace) -> int:
    settings = GenerateSettings(preset=args.preset, n=args.n, seed=args.seed,
                                start=args.start, fill=args.fill, name=args.name)
    scenario = generate(settings)
    write_scenario(scenario, args.output)
    if not args.quiet:
        print(f"wrote {args.output}: {scenario.n} positioners, {scenario.targets.m} targets")
    return EXIT_OK


def _run_rollout(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    fs = _field_settings(args, scenario)
    st = RolloutSettings(dt_s=args.dt, t_max_s=args.t_max, converge_tol_mm=args.tol,
                         priority_layer=not args.no_priority, control=args.control)
    with _busy(args, f"{args.field.upper()} rollout"):
        result = run_rollout(build_rollout(scenario, fs, st), st)
    report = rollout_report(scenario, result)
    out = Path(args.out)
    with atomic_open(out / "trajectories.npz", "wb") as fh:
        np.savez_compressed(fh, times_s=result.times, q_deg=result.q,
                            positioner_id=scenario.positioners.ids)
    atomic_write_json(out / "report.json", report)
    if args.json:
        print(json.dumps(report, indent=2))
    elif not args.quiet:
        print(f"{scenario.name}: {args.field.upper()} rollout {result.status.value}: "
              f"{result.n_converged}/{result.n_targeted} converged, motion "
              f"{result.motion_time_s:.1f} s, min clearance {report['min_clearance_mm']:.3f} mm, "
              f"{result.wall_time_s:.2f} s wall -> {out}")
    return EXIT_OK if result.n_converged == result.n_targeted else EXIT_INFEASIBLE


def _run_seek(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    checked = check(scenario)
    if not checked.feasible:
        print(f"planner: {scenario.name}: the assignment is infeasible; seeking needs a "
              "feasible one", file=sys.stderr)
        _print_check(checked, lambda line: print(line, file=sys.stderr))
        return EXIT_INFEASIBLE
    with _busy(args, "seeking completeness"):
        result = seek(scenario, _field_settings(args, scenario),
                      SeekSettings(lambda3_max_fraction=args.lambda3_max,
                                   tolerance_mm=args.tol))
    out = Path(args.out)
    write_scenario(result.scenario, out)
    doc = result.to_json()
    atomic_write_json(out.with_suffix(".changes.json"), doc)
    if args.json:
        print(json.dumps(doc, indent=2))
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


def _run_plan(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    with _stage_progress(enabled=not (args.quiet or args.json)) as on_stage:
        result = plan(scenario, _plan_settings(args),
                      on_stage and (lambda name: on_stage(f"planning: {name}")))
    report = result.report(scenario)
    if result.table is None:
        print(f"planner: {scenario.name}: no verified plan; nothing written", file=sys.stderr)
        for a in result.attempts:
            print(f"  {a.strategy}: {a.detail}", file=sys.stderr)
        if args.json:
            print(json.dumps(report, indent=2))
        return EXIT_NO_PLAN
    out = Path(args.out)
    write_plan(result, scenario, out)
    for fmt in set(args.format) - {"csv"}:       # write_plan wrote the csv
        export_table(result.table, fmt, out / FORMAT_FILES[fmt])
    if args.json:
        print(json.dumps(report, indent=2))
    elif not args.quiet:
        print(f"{scenario.name}: {result.status.value} ({result.strategy}), "
              f"{report['reached']}/{report['targets']} targets, makespan "
              f"{report['makespan_s']:.2f} s (bound {report['lower_bound_s']:.2f} s, "
              f"x{report['makespan_over_bound']}), min clearance "
              f"{report['min_clearance_mm']:.3f} mm, {result.timings_s['total']:.2f} s -> {out}")
        if result.simplified is not None:
            s = result.simplified
            print(f"  simplified: {s.knots_before} -> {s.knots_after} knots (at most "
                  f"{s.max_knots_after} per positioner), deviation {s.max_deviation_deg:.4f} "
                  f"deg, makespan {s.makespan_after_s - s.makespan_before_s:+.3f} s")
        for u in result.unreached[:REPORT_LIMIT]:
            print(f"  unreached {u.positioner}: {u.reason}: {u.detail}")
    return EXIT_OK if result.status is PlanStatus.COMPLETE else EXIT_INFEASIBLE


def _run_batch(args: argparse.Namespace) -> int:
    settings = BatchSettings(plan=_plan_settings(args),
                             workers=args.workers, scheduler=args.scheduler,
                             resume=args.resume, retries=args.retries)
    with _batch_progress(enabled=not (args.quiet or args.json)) as on_progress:
        result = run_batch(args.scenarios, args.out, settings, on_progress)
    if args.json:
        print(json.dumps({"complete": result.ok, "counts": result.counts,
                          "fields": [f.to_json() for f in result.fields]}, indent=2))
    elif not args.quiet:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(result.counts.items()))
        print(f"{len(result.fields)} fields in {result.wall_time_s:.1f} s: {counts} -> "
              f"{args.out}/summary.csv")
        for f in result.fields:
            if not f.ok:
                print(f"  {f.name}: {f.status}: {f.reason}")
    return EXIT_OK if result.ok else EXIT_INFEASIBLE


def _rich_progress(enabled: bool):
    """rich.progress when enabled, installed and stderr is a terminal, else None."""
    if not (enabled and sys.stderr.isatty()):
        return None
    try:
        import rich.progress
    except ImportError:
        return None
    return rich.progress


@contextlib.contextmanager
def _stage_progress(enabled: bool):
    """A spinner naming the running stage of ``plan`` (stderr), else nothing."""
    rp = _rich_progress(enabled)
    if rp is None:
        yield None
        return
    with rp.Progress(rp.SpinnerColumn(), rp.TextColumn("{task.description}"),
                     rp.TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("", total=None)
        yield lambda name: bar.update(task, description=name)


@contextlib.contextmanager
def _busy(args: argparse.Namespace, what: str):
    """A spinner saying ``what`` runs, on a terminal without -q / --json."""
    with _stage_progress(enabled=not (args.quiet or getattr(args, "json", False))) as on:
        if on is not None:
            on(what)
        yield


@contextlib.contextmanager
def _batch_progress(enabled: bool):
    """A rich progress bar on a terminal (stderr), else nothing."""
    rp = _rich_progress(enabled)
    if rp is None:
        yield None
        return
    with rp.Progress(rp.TextColumn("fields"), rp.BarColumn(), rp.MofNCompleteColumn(),
                     rp.TextColumn("{task.description}"), rp.TimeElapsedColumn(),
                     transient=True) as bar:
        task = bar.add_task("", total=None)

        def update(p: BatchProgress) -> None:
            bar.update(task, total=p.total, completed=p.done,
                       description=f"running {p.running}, failed {p.failed}")
        yield update


def _run_export(args: argparse.Namespace) -> int:
    table, _ = _plan_folder(args.plan_dir)
    export_table(table, args.format, args.output)
    if not args.quiet:
        print(f"{args.plan_dir}: {table.n} positioners, {int(table.knot_counts.sum())} knots, "
              f"makespan {table.makespan_s:.3f} s -> {args.output} ({args.format})")
    return EXIT_OK


def _plan_folder(folder: str, scenario: Scenario | None = None) -> tuple[CommandTable, dict]:
    """The command table and report (empty when absent) of a plan folder; with a
    scenario, the table must hold exactly its positioners."""
    table = read_commands(Path(folder) / "commands.csv")
    have = set(table.ids.tolist())
    want = set() if scenario is None else set(scenario.positioners.ids.tolist())
    if scenario is not None and have != want:
        extra, missing = sorted(have - want), sorted(want - have)
        raise CommandTableError(str(Path(folder) / "commands.csv"), None,
                                f"not a plan of scenario {scenario.name!r}: {len(missing)} of "
                                f"its positioners missing (first {missing[:3]}), {len(extra)} "
                                f"unknown (first {extra[:3]})")
    report_path = Path(folder) / "report.json"
    if not report_path.exists():
        return table, {}
    try:
        return table, json.loads(report_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(str(report_path), f"cannot read the report: {exc}") from exc


def _run_plot(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.plan:
        table, report = _plan_folder(args.plan, scenario)
        end = table.end_pose(scenario.positioners.ids)
        unreached = {int(u["positioner"]): u["reason"] for u in report.get("unreached", [])}
        title = (f"{scenario.name}: {report.get('status', 'plan')}, "
                 f"{report.get('reached', '?')}/{report.get('targets', '?')} targets, makespan "
                 f"{table.makespan_s:.2f} s")
    else:
        checked = check(scenario)
        end = checked.end_pose
        unreached = {p.positioner: p.kind for p in checked.problems}
        title = (f"{scenario.name}: {'feasible' if checked.feasible else 'INFEASIBLE'}, "
                 f"{scenario.targets.m} targets, {len(checked.problems)} problems")
    plot_field(scenario, args.output, end, unreached, title, PlotSettings(dpi=args.dpi))
    _summary(args, {"output": args.output, "positioners": scenario.n,
                    "highlighted": len(unreached)},
             f"{scenario.name}: {scenario.n} positioners, {len(unreached)} highlighted -> "
             f"{args.output}")
    return EXIT_OK


def _summary(args: argparse.Namespace, doc: dict, line: str) -> None:
    """Print ``doc`` as JSON with --json, else ``line`` unless --quiet."""
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        print(line)


def _run_animate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    table, _ = _plan_folder(args.plan, scenario)
    st = PlotSettings(dpi=args.dpi, fps=args.fps, max_frames=args.frames, warn_mm=args.warn)
    with _busy(args, "animating"):
        frames = animate_plan(scenario, table, args.output, st)
    _summary(args, {"output": args.output, "frames": frames, "fps": args.fps,
                    "makespan_s": round(table.makespan_s, 6)},
             f"{scenario.name}: {frames} frames at {args.fps} fps over {table.makespan_s:.2f} s "
             f"-> {args.output}")
    return EXIT_OK


def _run_verify(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    table = read_commands(args.commands)
    with _busy(args, f"verifying {table.n} positioners"):
        result = verify(scenario, table)
    doc = result.to_json()
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        verdict = "verified" if result.ok else f"FAILED ({len(result.violations)} violations)"
        print(f"{scenario.name}: {args.commands}: {verdict}; makespan {result.makespan_s:.3f} s, "
              f"min clearance {result.min_clearance_mm:.3f} mm, targets reached "
              f"{doc['reached']}/{doc['targets']} ({result.wall_time_s:.2f} s)")
        for v in result.violations[:REPORT_LIMIT]:
            other = "" if v.other is None else f" / {v.other}"
            print(f"  {v.kind:<18} positioner {v.positioner}{other} at t={v.t_s:.3f} s: "
                  f"{v.detail} ({v.value:.4f}, limit {v.limit:.4f})")
    return EXIT_OK if result.ok else EXIT_INFEASIBLE


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * args.verbose if not args.quiet else logging.ERROR
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(levelname)s: %(message)s")
    try:
        return args.run(args)
    except PlannerError as exc:
        print(f"planner: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("planner: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
