"""The ``planner`` command's arguments: one subcommand per job, defaults shown in
every ``--help``, and each subcommand's help lists the exit codes it can return."""
from __future__ import annotations

import argparse
from collections.abc import Callable

from ..feasibility.completeness import DEFAULT_TOLERANCE_MM
from ..feasibility.seek import SeekSettings
from ..io.export import FORMATS
from ..model.generate import PRESETS
from ..model.motion import TimingSettings
from ..optimise.catchup_qp import CatchUpSettings
from ..pipeline.batch import BatchSettings
from ..potential.apf import ATTRACTIONS, FIELDS, REPULSIONS
from ..potential.rollout import CONTROLS, RolloutSettings
from ..retime.warp import WarpSettings
from ..search.schedule import ScheduleSettings
from ..version import __version__
from ..viz.plot import PlotSettings
from . import flags

EXIT_OK, EXIT_INFEASIBLE, EXIT_INPUT, EXIT_NO_PLAN = 0, 1, 2, 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143

#: What each exit code means, per subcommand (the help lists only these).
EXIT_CODES: dict[str, dict[int, str]] = {
    "check": {0: "the assignment is feasible", 1: "infeasible (the problems are listed)"},
    "rollout": {0: "every targeted positioner converged", 1: "some did not"},
    "seek": {0: "every neighbourhood predicted complete", 1: "some are not"},
    "plan": {0: "complete and verified: the folder is written",
             1: "verified but incomplete: the folder is written, the unreached are listed",
             3: "no verified plan could be produced: nothing written"},
    "export": {0: "the table verified against its scenario and was exported",
               1: "refused: the table changed since it was planned, or fails verification; "
                  "nothing written"},
    "verify": {0: "verified", 1: "violations (listed)"},
    "batch": {0: "every field complete and verified", 1: "some are not (the summary says why)"},
    "night": {0: "every field planned complete and verified: the folder is written",
              1: "every field verified, some incomplete: the folder is written",
              3: "a field has no verified plan: the night ends before it; the folder holds "
                 "the fields planned before it"},
    "plot": {0: "the image is written"},
    "animate": {0: "the animation is written"},
    "generate": {0: "the scenario is written"},
}
COMMON_CODES = {2: "malformed input or bad flags: one-line message, nothing written",
                130: "interrupted (Ctrl-C): nothing written", 143: "terminated (SIGTERM): "
                "nothing written"}


def epilog(command: str) -> str:
    codes = {**EXIT_CODES[command], **COMMON_CODES}
    lines = [f"  {k:>3}  {v}" for k, v in sorted(codes.items())]
    return "exit codes:\n" + "\n".join(lines) + "\n\nunits: mm, deg, s"


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written, and every option's default in its help (where it has
    one: not for switches and options that are off unless given)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (default is None or default is False or default == [] or default == argparse.SUPPRESS
                or "%(default)" in text
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


Runner = Callable[[argparse.Namespace], int]


def build_parser(runners: dict[str, Runner]) -> argparse.ArgumentParser:
    """The parser; ``runners`` maps each subcommand to the function that runs it."""
    p = _Parser(prog="planner", description="Trajectory planner for robotic fiber "
                "positioners (fiberpos-planner).", formatter_class=_Formatter)
    p.add_argument("--version", action="version", version=f"fiberpos-planner {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    common = _Parser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="log more (-vv: debug)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="print nothing but errors")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def command(name: str, help_text: str, description: str,
                scenario: bool = True, json_what: str | None = None) -> argparse.ArgumentParser:
        c = sub.add_parser(name, parents=[common], help=help_text, description=description,
                           epilog=epilog(name), formatter_class=_Formatter)
        if scenario:
            c.add_argument("scenario", help="scenario file (fiberpos-scenario/1 JSON)")
        if json_what:
            c.add_argument("--json", action="store_true", help=f"print {json_what} as JSON")
        c.set_defaults(run=runners[name])
        return c

    c = command("check", "is the target assignment feasible?",
                "Check start poses, reachability of every target within the joint ranges, "
                "and end-pose collisions (positioners and fiducials).", json_what="the result")
    c.add_argument("--completeness", action="store_true",
                   help="also predict, from the completeness equation, which neighbourhoods' "
                   "field equilibria sit off their targets")
    _field_flags(c)
    c.add_argument("--tol", type=flags.positive_float, default=DEFAULT_TOLERANCE_MM,
                   help="predicted displacement above which a neighbourhood is incomplete, mm")

    r = command("rollout", "run an APF/CAPF potential-field rollout",
                "Simulate the potential field (with the priority layer) until every "
                "positioner converges or the rollout stalls; write DIR/report.json and "
                "DIR/trajectories.npz (times s, q deg), the folder whole or not at all.",
                json_what="the report")
    _out(r, "output folder")
    _field_flags(r)
    r.add_argument("--control", choices=CONTROLS, default="preconditioned",
                   help="control law: field preconditioned by the goal metric, or the plain "
                   "joint gradient (the paper's)")
    r.add_argument("--dt", type=flags.positive_float, default=RolloutSettings.dt_s,
                   help="time step, s")
    r.add_argument("--t-max", type=flags.positive_float, default=RolloutSettings.t_max_s,
                   help="simulated time budget, s")
    r.add_argument("--tol", type=flags.positive_float, default=RolloutSettings.converge_tol_mm,
                   help="convergence tolerance on the tip, mm")
    r.add_argument("--no-priority", action="store_true", help="disable the priority layer")

    k = command("seek", "seek parameters/assignment predicted complete",
                "Completeness seeking (paper Sec. 5.2): search lambda3, then IK-branch flips "
                "and target swaps, until the completeness equation predicts every "
                "neighbourhood complete. Writes the modified scenario to FILE and what "
                "changed, and why, to FILE with suffix .changes.json. No target is ever "
                "dropped.", json_what="the change list")
    _out(k, "modified scenario to write (JSON)")
    _field_flags(k)
    k.add_argument("--lambda3-max", type=flags.nonneg_float,
                   default=SeekSettings.lambda3_max_fraction,
                   help="search lambda3 up to this fraction of lambda1")
    k.add_argument("--tol", type=flags.positive_float, default=DEFAULT_TOLERANCE_MM,
                   help="predicted displacement above which a neighbourhood is incomplete, mm")

    pl = command("plan", "plan, verify and write a command table",
                 "Plan every positioner's motion from its start to its end pose, verify the "
                 "command table independently, and only then write the folder DIR, whole: "
                 "commands.csv, report.json and manifest.json (the scenario's and the "
                 "table's sha256, the settings, the verification).", json_what="the report")
    _out(pl, "output folder (refused if it exists and is not empty, unless --force)")
    _plan_flags(pl)
    pl.add_argument("--workers", dest="plan_workers", type=flags.positive_int, metavar="N",
                    help="processes to plan in (default: the cores available to this "
                    "process); the plan is the same with any number, only its speed changes")
    pl.add_argument("--format", choices=FORMATS, action="append", default=[],
                    help="also write the table in this format (repeatable): jaeger -> "
                    "DIR/trajectory.yaml, parquet -> DIR/commands.parquet")
    _jaeger_flags(pl)
    pl.add_argument("--from", dest="start_from", metavar="PLAN_DIR",
                    help="start every positioner where the plan in PLAN_DIR ends (the next "
                    "observation, without folding in between)")
    pl.add_argument("--to", dest="to", choices=("targets", "fold"), default="targets",
                    help="plan to the scenario's targets, or every positioner to its fold "
                    "pose (the end of the night, or unwinding any tangle)")
    pl.add_argument("--reverse", action="store_true",
                    help="also plan the way back, from the plan's end poses to the fold, "
                    "into DIR/reverse/ (fold to targets and back, as SDSS-V's planner gives)")

    ex = command("export", "export a verified command table", scenario=False,
                 json_what="what was written",
                 description="Write the command table of PLAN_DIR in another format: csv "
                 "(the interchange table), jaeger (the SDSS-V controller's trajectory: YAML with "
                 "int robot ids, or {\"trajectory\": ...} JSON where FILE ends in .json; "
                 "times on its 0.5 ms grid, verified again there) or "
                 "parquet (needs the parquet extra). The table is verified again against "
                 "its scenario first (the manifest's, or --scenario) and refused, nothing "
                 "written, if it changed since planning or fails verification; a table "
                 "edited by hand exports only with --scenario, once it verifies.")
    ex.add_argument("plan_dir", metavar="PLAN_DIR", help="folder written by planner plan")
    ex.add_argument("--format", choices=FORMATS, required=True, help="output format")
    _out(ex, "file to write")
    ex.add_argument("--scenario", metavar="FILE",
                    help="verify against this scenario (default: the one in the manifest)")
    _jaeger_flags(ex)

    ve = command("verify", "verify a command table",
                 "Check a command table as the motors would run it (linear interpolation "
                 "between knots): start poses, joint ranges, velocity and finite-difference "
                 "acceleration limits, capsule clearance along the whole motion "
                 "(conservative continuous check) and targets reached.", json_what="the result")
    ve.add_argument("commands", help="command table (commands.csv)")
    ve.add_argument("--skew-s", type=flags.nonneg_float, default=0.0, metavar="S",
                    help="also check that no pair touches when any positioner starts up to "
                    "S s late (every lag of every neighbour pair in [-S, S])")

    b = command("batch", "plan many fields in parallel (Dask)", scenario=False,
                json_what="the summary",
                description="Plan every SCENARIO on a dask.distributed cluster (a local one "
                "by default), one task per field. Each field's verified outputs go to "
                "DIR/<file stem>/ as `planner plan` writes them; DIR/summary.csv and "
                "DIR/summary.json are updated as fields finish. A malformed, infeasible or "
                "crashing field is recorded with its reason and the batch goes on. Needs "
                "the batch extra: pip install 'fiberpos-planner[batch]'.")
    b.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files (JSON)")
    _out(b, "output folder (refused if not empty, unless --resume or --force)")
    where = b.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=flags.positive_int, default=BatchSettings.workers,
                       help="worker processes of the local cluster")
    b.add_argument("--cores-per-field", type=flags.positive_int, default=None, metavar="N",
                   help="worker processes each field's plan may use (default: on a local "
                   "cluster all the cores, taken as other fields free them; 1 with "
                   "--scheduler); the plans are the same with any N")
    b.add_argument("--resume", action="store_true",
                   help="keep the fields whose verified outputs already exist in DIR")
    b.add_argument("--retries", type=flags.nonneg_int, default=BatchSettings.retries,
                   help="re-runs of a field whose worker was lost")
    _plan_flags(b)

    n = command("night", "plan fields one after another, each from the last one's end",
                scenario=False, json_what="night.json",
                description="Plan the SCENARIOs in order: the first from its own start, each "
                "next one from where the last plan ended (as `plan NEXT --from`), so the "
                "night runs target to target without folding in between; and, unless "
                "--no-compare, each against the way through the fold (the last field's end "
                "back to the fold, then out to this field's targets). Every field's plan "
                "goes to DIR/NN-<file stem>/ as `planner plan` writes it (from the second on "
                "with the scenario as planned), and DIR/night.json lists each field's "
                "makespan and the time saved against the fold.")
    n.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                   help="scenario files (JSON) of the same positioners, in observing order")
    _out(n, "output folder")
    n.add_argument("--no-compare", action="store_true",
                   help="do not plan the way through the fold (faster; no time saved)")
    _plan_flags(n)

    po = command("plot", "draw the field, or a plan's end poses (PNG, SVG, PDF)",
                 "Draw the focal plane: bases, patrol discs, start poses (grey), end poses as "
                 "beta-arm capsules to scale, targets, fiducials, the closest approach of "
                 "two end poses, and the unreached positioners in colour with their reason. "
                 "Without --plan the end poses and problems are check's. The format follows "
                 "the file's suffix. Needs the plot extra.", json_what="what was drawn")
    po.add_argument("--plan", metavar="DIR", help="folder written by planner plan")
    _out(po, "image to write (.png, .svg or .pdf)")
    po.add_argument("--dpi", type=flags.positive_int, default=PlotSettings.dpi,
                    help="dots per inch")
    po.add_argument("--ids", action="store_true", help="label every positioner with its id")

    an = command("animate", "animate a plan (GIF, or MP4 with ffmpeg)",
                 "Animate the motion of a plan's command table: capsules turn orange where a "
                 "pair comes within --warn mm and red on contact; a strip below shows the "
                 "field's minimum clearance over time, mm, with the closest moment marked. "
                 "Needs the plot extra.", json_what="what was drawn")
    an.add_argument("--plan", metavar="DIR", required=True, help="folder written by planner plan")
    _out(an, "animation to write (.gif or .mp4)")
    an.add_argument("--fps", type=flags.positive_int, default=PlotSettings.fps,
                    help="frames per second")
    an.add_argument("--frames", type=flags.positive_int, default=PlotSettings.max_frames,
                    help="frames at most, spread over the makespan")
    an.add_argument("--warn", type=flags.nonneg_float, default=PlotSettings.warn_mm,
                    help="clearance marked as critical, mm")
    an.add_argument("--dpi", type=flags.positive_int, default=PlotSettings.animate_dpi,
                    help="dots per inch of the frames")

    s = sub.add_parser("scenario", help="scenario tools", formatter_class=_Formatter)
    ssub = s.add_subparsers(dest="scenario_command", required=True, parser_class=_Parser)
    g = ssub.add_parser("generate", parents=[common], formatter_class=_Formatter,
                        help="generate a hexagonal field with random targets",
                        epilog=epilog("generate"),
                        description="Generate a round hexagonal field with collision-free "
                        "start poses and random feasible targets.")
    g.add_argument("--preset", required=True, choices=sorted(PRESETS),
                   help="robot model and pitch: " + "; ".join(
                       f"{k}: {v.description}" for k, v in PRESETS.items()))
    g.add_argument("--n", type=flags.positive_int, required=True, help="number of positioners")
    g.add_argument("--seed", type=flags.nonneg_int, default=0, help="random seed")
    g.add_argument("--start", choices=("folded", "random"), default="folded",
                   help="start poses: folded or random collision-free")
    g.add_argument("--fill", type=flags.fraction, default=1.0,
                   help="fraction of positioners given a target, in (0, 1]")
    g.add_argument("--vary", type=flags.nonneg_float, default=0.0, metavar="FRACTION",
                   help="a calibrated model per positioner: arm lengths and buffers within "
                   "FRACTION of the preset's, speeds within twice that, an alpha offset, "
                   "beta ranges mixed between [0, 180], [-10, 190] and [0, 360] (at most 0.2)")
    g.add_argument("--fiducials", type=flags.nonneg_int, default=0, metavar="N",
                   help="N fiducials between the robots (at centres of base triangles)")
    g.add_argument("--disabled", type=flags.nonneg_float, default=0.0, metavar="FRACTION",
                   help="FRACTION of the positioners disabled (stuck at random poses, no "
                   "target), in [0, 1)")
    g.add_argument("--name", help="scenario name (default PRESET-N-sSEED)")
    _out(g, "file to write (JSON)")
    g.set_defaults(run=runners["generate"])
    return p


def _jaeger_flags(p: argparse.ArgumentParser) -> None:
    """The jaeger format's robot ids and time offset."""
    p.add_argument("--id-map", metavar="FILE",
                   help="jaeger format: scenario id -> robot id (CSV positioner_id,robot_id "
                   "or a JSON object); without it the scenario ids must be 1-2047")
    p.add_argument("--t0", type=flags.nonneg_float, default=0.0, metavar="S",
                   help="jaeger format: seconds added to every time (jaeger's own paths "
                   "start at 0.1 or 1 s)")


def _out(p: argparse.ArgumentParser, what: str) -> None:
    """The output option, one name on every subcommand (``-o`` and ``--output`` are
    aliases), and ``--force`` to replace an existing output as a whole."""
    p.add_argument("--out", "-o", "--output", dest="out", metavar="PATH", required=True,
                   help=what)
    p.add_argument("--force", action="store_true",
                   help="replace an existing output as a whole (only once the new one is "
                   "complete)")


def _field_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--field", choices=FIELDS, default="capf", help="potential field")
    p.add_argument("--repulsion", choices=REPULSIONS, default="capsule",
                   help="repulsion between beta-arm capsules or fiber tips (the paper's)")
    p.add_argument("--attraction", choices=ATTRACTIONS, default="joint",
                   help="attractive term in joint space or tip space (the paper's)")
    for name, meaning in (("lambda1", "attractive gain"), ("lambda2", "repulsive gain"),
                          ("lambda3", "cooperative gain (CAPF)")):
        p.add_argument(f"--{name}", type=flags.nonneg_float,
                       help=f"{meaning}; default: the scenario's")
    p.add_argument("--activation-radius", "--D", dest="D", type=flags.positive_float,
                   metavar="MM", help="distance under which two arms repel each other, mm "
                   "(the paper's D; default: the scenario's, or derived from the robot)")
    p.add_argument("--safety-radius", "--d", dest="d", type=flags.positive_float,
                   metavar="MM", help="distance at which the repulsion becomes infinite, mm "
                   "(the paper's d; default: the scenario's, or derived from the robot)")


def _plan_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--skew-s", type=flags.nonneg_float, default=0.0, metavar="S",
                   help="make the plan collision-free when any positioner starts up to S s "
                   "late, whatever the mix of delays (start offsets, checked over every "
                   "lag; no plan if it cannot be made so)")
    p.add_argument("--dt", type=flags.positive_float, default=TimingSettings.dt_s,
                   help=f"knot spacing of the direct and whole-field strategies, s (the "
                   f"schedule keeps its {ScheduleSettings.dt_s} s grid)")
    p.add_argument("--seed", type=flags.nonneg_int, default=ScheduleSettings.seed,
                   help="seed of the schedule's random tie-breaks")
    p.add_argument("--max-knots", type=flags.knot_count, metavar="N",
                   help="at most N knots per positioner: the verified table is simplified, "
                   "verified again and repaired, and nothing is written if it fails")
    p.add_argument("--no-warp", action="store_true",
                   help="keep the plan's one clock: no per-positioner retiming of a plan "
                   f"over {WarpSettings.min_ratio:g}x the lower bound")
    p.add_argument("--no-shorten", action="store_true",
                   help="retime the plan's own paths: no shortcuts before the retiming")
    p.add_argument("--no-catch-up", action="store_true",
                   help="keep the retimed plan: the positioners that end it last are not "
                   "re-timed around the others")
    p.add_argument("--catch-up-qps", type=flags.positive_int, default=CatchUpSettings.qp_budget,
                   metavar="N", help="QPs the catch-up may solve, at most (more: shorter "
                   "motion, longer planning)")
    p.add_argument("--tolerance", type=flags.positive_float, metavar="DEG",
                   help="drop knots while the motion stays within DEG deg of the planned one "
                   "(with --max-knots: whichever binds first)")
