"""What ``plan`` returns (``PlanResult``: status, the verified table, each strategy's
attempt, the stages' wall times) and ``write_plan``, which writes it as a folder."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_dir, atomic_write_json, claim_output
from ..io.export import FORMAT_FILES, CommandTable, write_commands
from ..io.formats import export_table
from ..io.jaeger import JaegerSettings
from ..io.manifest import MANIFEST_FILE, Manifest, file_sha256
from ..io.scenario_file import write_scenario
from ..model.scenario import Scenario
from ..retime.simplify import SimplifyResult
from ..verification import VerifyResult, for_jaeger
from ..version import __version__
from .settings import PlanSettings


class PlanStatus(str, Enum):
    """COMPLETE: verified, every feasible target reached; INCOMPLETE: verified, some
    targets unreached, each with a reason; NO_PLAN: no candidate verified."""

    COMPLETE = "complete"
    INCOMPLETE = "incomplete"
    NO_PLAN = "no_plan"


class UnreachedReason(str, Enum):
    """Why a target is not reached: UNREACHABLE, outside the arm's reach or joint
    ranges; END_COLLISION, its end pose collides with a higher-priority target's
    or a fiducial; DISABLED, its positioner is disabled, or its end pose overlaps a
    disabled positioner's arm; NO_PATH, no strategy found a verified plan that reaches
    it."""

    UNREACHABLE = "unreachable"
    DISABLED = "disabled"
    END_COLLISION = "end_collision"
    NO_PATH = "no_path"


@dataclass(frozen=True)
class Unreached:
    """A positioner whose target the plan does not reach, why, and a sentence of detail."""

    positioner: int
    reason: UnreachedReason
    detail: str

    def to_json(self) -> dict[str, object]:
        return {"positioner": self.positioner, "reason": self.reason.value,
                "detail": self.detail}


@dataclass(frozen=True)
class Attempt:
    """One stage's record in the report: the strategy (or polishing step) that ran,
    ok (its table verified), makespan_s (NaN without a table), detail (what it did,
    in words), wall_time_s."""

    strategy: str
    ok: bool
    makespan_s: float
    detail: str
    wall_time_s: float

    def to_json(self) -> dict[str, object]:
        return {"strategy": self.strategy, "verified": self.ok,
                "makespan_s": None if np.isnan(self.makespan_s) else round(self.makespan_s, 6),
                "detail": self.detail, "wall_time_s": round(self.wall_time_s, 6)}


@dataclass(frozen=True)
class Precheck:
    """The completeness equation over the whole field, before any motion is planned
    (:func:`planner.feasibility.completeness.predict`): predicted_complete; flagged, the
    ids of the positioners in neighbourhoods predicted incomplete (where the potential
    field's equilibrium misses a target: more than a direct move is needed);
    neighbourhoods, how many were predicted incomplete of ``assembled``; seconds."""

    predicted_complete: bool
    flagged: tuple[int, ...]
    neighbourhoods: int
    assembled: int
    seconds: float

    def to_json(self) -> dict[str, object]:
        return {"predicted_complete": self.predicted_complete, "flagged": list(self.flagged),
                "neighbourhoods": self.neighbourhoods, "assembled": self.assembled,
                "seconds": round(self.seconds, 6)}


@dataclass(frozen=True)
class Stage:
    """One stage that ran, in order: name, wall_s, the best verified makespan (s)
    before and after it (None: no verified table yet), verified (whether the stage's
    own table verified; None for stages without one), detail."""

    name: str
    wall_s: float
    makespan_before_s: float | None
    makespan_after_s: float | None
    verified: bool | None
    detail: str

    def to_json(self) -> dict[str, object]:
        def r(x: float | None) -> float | None:
            return None if x is None else round(x, 6)
        return {"name": self.name, "wall_s": round(self.wall_s, 6),
                "makespan_before_s": r(self.makespan_before_s),
                "makespan_after_s": r(self.makespan_after_s), "verified": self.verified,
                "detail": self.detail}


def stages_of(attempts: tuple[Attempt, ...], timings: dict[str, float],
              precheck: Precheck | None) -> tuple[Stage, ...]:
    """The stages in the order they ran: check, precheck, lower bound, then every
    attempt (strategies, polishing), with the best makespan before and after each."""
    out = [Stage("check", timings.get("check", 0.0), None, None, None, "end poses resolved")]
    if precheck is not None:
        out.append(Stage("precheck", precheck.seconds, None, None, None,
                         f"completeness equation: {precheck.neighbourhoods} of "
                         f"{precheck.assembled} neighbourhoods predicted incomplete"))
    out.append(Stage("lower_bound", timings.get("lower_bound", 0.0), None, None, None,
                     "Ruckig's time-optimal single moves"))
    best: float | None = None
    for a in attempts:
        stage = attempt_stage(a, best)
        best = stage.makespan_after_s
        out.append(stage)
    return tuple(out)


def attempt_stage(a: Attempt, best: float | None) -> Stage:
    """The stage of attempt ``a``, after attempts whose shortest verified table is
    ``best`` s (None: no verified table yet)."""
    after = best
    if a.ok and not np.isnan(a.makespan_s):   # the shortest verified table so far
        after = a.makespan_s if best is None else min(best, a.makespan_s)
    return Stage(a.strategy, a.wall_time_s, best, after, a.ok, a.detail)


@dataclass(frozen=True)
class PlanResult:
    """What ``plan`` returns: the status, the verified table (None with NO_PLAN) and
    its verification, the strategy that made it, the unreached targets, the lower
    bound (s: the slowest straight single move at the motors' limits), every attempt,
    the stages' wall times (s) and the settings used; ``static_bound_s``: the bound
    counting the detours that fiducials and disabled arms force (None: not computed),
    which the planner's deadlines use."""

    status: PlanStatus
    table: CommandTable | None
    verification: VerifyResult | None
    strategy: str | None
    unreached: tuple[Unreached, ...]
    targets: int
    lower_bound_s: float
    attempts: tuple[Attempt, ...]
    timings_s: dict[str, float]
    settings: PlanSettings
    simplified: SimplifyResult | None = None
    precheck: Precheck | None = None
    static_bound_s: float | None = None

    @property
    def bound_s(self) -> float:
        """The best lower bound (s) known: ``static_bound_s`` where the fixed things
        force a move off its straight line for longer than ``lower_bound_s``."""
        return max(self.lower_bound_s, self.static_bound_s or 0.0)

    @property
    def stages(self) -> tuple[Stage, ...]:
        """Every stage that ran, in order (see :class:`Stage`)."""
        return stages_of(self.attempts, self.timings_s, self.precheck)

    @property
    def makespan_s(self) -> float:
        return self.table.makespan_s if self.table is not None else float("nan")

    def report(self, scenario: Scenario, unreached_limit: int = 1000) -> dict[str, object]:
        """The ``report.json`` document (``fiberpos-report/1``)."""
        ver = self.verification
        mk = self.makespan_s
        return {
            "format": "fiberpos-report/1", "planner_version": __version__,
            "scenario": scenario.name, "positioners": scenario.n,
            "status": self.status.value,
            "complete": self.status is PlanStatus.COMPLETE,
            "targets": self.targets, "reached": self.targets - len(self.unreached),
            "unreached": [u.to_json() for u in self.unreached[:unreached_limit]],
            "unreached_count": len(self.unreached), "strategy": self.strategy,
            "makespan_s": None if np.isnan(mk) else round(mk, 6),
            "lower_bound_s": round(self.lower_bound_s, 6),
            "makespan_over_bound": (None if np.isnan(mk) or self.lower_bound_s <= 0
                                    else round(mk / self.lower_bound_s, 4)),
            "static_bound_s": round(self.bound_s, 6),
            "makespan_over_static_bound": (None if np.isnan(mk) or self.bound_s <= 0
                                           else round(mk / self.bound_s, 4)),
            "min_clearance_mm": None if ver is None else round(ver.min_clearance_mm, 6),
            "knots": None if self.table is None else int(self.table.knot_counts.sum()),
            "verification": None if ver is None else ver.to_json(limit=20),
            "attempts": [a.to_json() for a in self.attempts],
            "precheck": None if self.precheck is None else self.precheck.to_json(),
            "stages": [st.to_json() for st in self.stages],
            "simplification": (None if self.simplified is None
                               else self.simplified.to_json(self.settings.simplify)),
            "timings_s": {k: round(v, 6) for k, v in self.timings_s.items()},
            "settings": {"dt_s": self.settings.timing.dt_s,
                         "limit_margin": self.settings.timing.limit_margin,
                         "strategies": list(self.settings.strategies),
                         "whole_field_max": self.settings.whole_field_max,
                         "simplify": asdict(self.settings.simplify),
                         "warp": asdict(self.settings.warp),
                         "schedule": asdict(self.settings.schedule),
                         "verify": {k: getattr(self.settings.verify, k)
                                    for k in self.settings.verify.__dataclass_fields__}},
        }


def write_plan(result: PlanResult, scenario: Scenario, folder: str | Path, *,
               scenario_file: str | Path | None = None, formats: tuple[str, ...] = (),
               force: bool = False, jaeger: JaegerSettings | None = None,
               embed_scenario: bool = False,
               back: tuple[PlanResult, Scenario] | None = None) -> dict[str, object]:
    """Write the plan folder whole, or not at all: ``commands.csv``, ``report.json``,
    ``manifest.json`` (the scenario file's and the table's sha256, the settings, the
    verification) and the table in each of ``formats`` (see ``export.FORMAT_FILES``;
    jaeger's on its 0.5 ms time grid, verified again there, with ``jaeger``'s ids and
    offset). ``embed_scenario``: the scenario as planned is written beside the table
    as ``scenario.json`` and the manifest names that file (for a scenario that differs
    from any file, e.g. one starting where a previous plan ended). ``back``: the plan
    of the way back (and its scenario), written the same way into ``reverse/``.

    The folder is built as a temporary sibling and renamed into place, so no file of an
    earlier plan ever sits beside the new table; an existing non-empty ``folder`` is
    refused unless ``force``, which replaces it as a whole. Returns the report. Misuse
    (no verified table) raises ``ValueError``."""
    for r in (result,) + (() if back is None else (back[0],)):
        if r.table is None or r.verification is None or not r.verification.ok:
            raise ValueError("write_plan: the plan has no verified table")
    claim_output(folder, force)
    report = result.report(scenario)
    with atomic_dir(folder) as tmp:
        _write_contents(result, scenario, tmp, Path(folder).resolve(), scenario_file,
                        formats, jaeger, embed_scenario)
        if back is not None:
            (tmp / "reverse").mkdir()
            _write_contents(back[0], back[1], tmp / "reverse",
                            Path(folder).resolve() / "reverse", None, formats, jaeger, True)
    return report


def _write_contents(result: PlanResult, scenario: Scenario, tmp: Path, final: Path,
                    scenario_file: str | Path | None, formats: tuple[str, ...],
                    jaeger: JaegerSettings | None, embed_scenario: bool) -> None:
    """A plan folder's files, into ``tmp`` (to become ``final``)."""
    assert result.table is not None and result.verification is not None
    write_commands(result.table, tmp / "commands.csv")
    atomic_write_json(tmp / "report.json", result.report(scenario))
    for fmt in dict.fromkeys(formats):
        if fmt == "jaeger":
            export_table(for_jaeger(scenario, result.table, result.settings.verify), fmt,
                         tmp / FORMAT_FILES[fmt], jaeger)
        elif FORMAT_FILES[fmt] != "commands.csv":
            export_table(result.table, fmt, tmp / FORMAT_FILES[fmt])
    source = None if scenario_file is None else Path(scenario_file).resolve()
    digest = None if source is None else file_sha256(source)
    if embed_scenario:
        write_scenario(scenario, tmp / "scenario.json")
        source = final / "scenario.json"
        digest = file_sha256(tmp / "scenario.json")
    manifest = Manifest(
        scenario_name=scenario.name, scenario_path=None if source is None else str(source),
        scenario_sha256=digest,
        table_file="commands.csv", table_sha256=file_sha256(tmp / "commands.csv"),
        planner_version=__version__, verified=True,
        settings=asdict(result.settings), verification=result.verification.to_json(limit=0))
    atomic_write_json(tmp / MANIFEST_FILE, manifest.to_json())
