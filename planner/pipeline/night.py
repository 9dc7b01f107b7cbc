"""A night of fields planned target to target: each field starts where the last plan
ended, and is compared with the way through the fold (the previous field's end back
to the fold, then from the fold to this field's targets), which is what a planner
that always starts folded would run.

``plan_night(scenarios, settings)`` plans the fields in order and returns a
:class:`NightResult`; ``write_night(result, folder)`` writes one plan folder per field
(``NN-<name>/``, as ``planner plan`` writes them, the fields after the first with the
scenario as planned beside the table) and ``night.json``, the folder whole or not at
all. A field without a verified plan ends the night there: the next one would have
no known start.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ..io.atomic import atomic_dir, atomic_write_json, claim_output
from ..model.scenario import Scenario
from ..version import __version__
from .chain import fold_poses, starting_from, to_fold
from .plan import plan
from .result import PlanResult, write_plan
from .settings import PlanSettings


@dataclass(frozen=True)
class NightLeg:
    """One field of the night. scenario: as planned (the first as given, the others
    starting where the previous plan ended); result: its plan; via_fold_s: the
    makespans (s) of the previous end back to the fold and of the fold out to this
    field's targets (None for the first field, when not compared, or where either
    has no verified plan)."""

    scenario: Scenario
    result: PlanResult
    via_fold_s: tuple[float, float] | None = None

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def saved_s(self) -> float | None:
        """Time saved against going through the fold, s (negative: lost)."""
        if self.via_fold_s is None or self.result.table is None:
            return None
        return sum(self.via_fold_s) - self.result.table.makespan_s


@dataclass(frozen=True)
class NightResult:
    """The legs planned, in order; ``fields``: how many were asked for."""

    legs: tuple[NightLeg, ...]
    fields: int

    @property
    def planned(self) -> bool:
        """Every field has a verified plan."""
        return len(self.legs) == self.fields and all(
            leg.result.table is not None for leg in self.legs)

    @property
    def motion_s(self) -> float:
        """Summed makespans of the legs with a plan, s."""
        return sum(leg.result.table.makespan_s for leg in self.legs
                   if leg.result.table is not None)

    @property
    def saved_s(self) -> float:
        """Summed time saved against the fold, over the compared legs, s."""
        return sum(s for leg in self.legs if (s := leg.saved_s) is not None)

    def to_json(self) -> dict[str, object]:
        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else round(x, 6)
        return {"format": "fiberpos-night/1", "planner_version": __version__,
                "fields": self.fields, "planned": self.planned,
                "motion_s": num(self.motion_s), "saved_s": num(self.saved_s),
                "legs": [{"name": leg.name, "status": leg.result.status.value,
                          "makespan_s": num(leg.result.makespan_s),
                          "to_fold_s": num(leg.via_fold_s[0]) if leg.via_fold_s else None,
                          "from_fold_s": num(leg.via_fold_s[1]) if leg.via_fold_s else None,
                          "saved_s": num(leg.saved_s)} for leg in self.legs]}


def from_fold(scenario: Scenario) -> Scenario:
    """``scenario`` with every movable positioner starting at its fold pose."""
    rows, fold = fold_poses(scenario)
    start = scenario.start.copy()
    start[rows] = fold
    return replace(scenario, start=start, name=f"{scenario.name}-from-fold")


def plan_night(scenarios: Sequence[Scenario], settings: PlanSettings | None = None,
               compare: bool = True,
               on_stage: Callable[[str], None] | None = None) -> NightResult:
    """Plan ``scenarios`` in order, each from where the last plan ended (see the
    module docstring); with ``compare``, also the way through the fold for every
    field after the first. ``on_stage(text)`` is told each plan's stages."""
    st = settings or PlanSettings()

    def run(scenario: Scenario, what: str) -> PlanResult:
        tell = None if on_stage is None else (lambda name: on_stage(f"{what}: {name}"))
        return plan(scenario, st, tell)

    legs: list[NightLeg] = []
    for scenario in scenarios:
        prev = legs[-1] if legs else None
        if prev is not None:
            assert prev.result.table is not None
            scenario = starting_from(scenario, prev.result.table, f"{prev.name} (planned)")
        result = run(scenario, scenario.name)
        via = None
        if compare and prev is not None and result.table is not None:
            home = run(to_fold(scenario), f"{scenario.name} through the fold")
            out = run(from_fold(scenario), f"{scenario.name} from the fold")
            if home.table is not None and out.table is not None:
                via = (home.table.makespan_s, out.table.makespan_s)
        legs.append(NightLeg(scenario, result, via))
        if result.table is None:
            break
    return NightResult(tuple(legs), len(scenarios))


def write_night(night: NightResult, folder: str | Path, scenario_files: Sequence[str],
                force: bool = False) -> None:
    """``folder/NN-<name>/`` per planned field and ``folder/night.json``, whole or
    not at all (an existing non-empty folder is refused unless ``force``)."""
    claim_output(folder, force)
    with atomic_dir(folder) as tmp:
        for k, (leg, file) in enumerate(zip(night.legs, scenario_files, strict=False)):
            if leg.result.table is None:
                continue
            write_plan(leg.result, leg.scenario, tmp / f"{k + 1:02d}-{Path(file).stem}",
                       scenario_file=file, embed_scenario=k > 0)
        atomic_write_json(tmp / "night.json", night.to_json())
