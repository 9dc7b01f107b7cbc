"""fiberpos-planner: trajectory planning for robotic fiber positioners.

Units everywhere: mm, deg, s. The public API is listed in ``__all__``; each name is
imported from its stage's subpackage on first use, so ``import planner`` is quick and
``help(planner.plan)`` shows the function's own docstring.

Stages (subpackages): ``model`` (robot, scenario, geometry, errors), ``io`` (files),
``feasibility`` (check, completeness equation, seeking), ``potential`` (APF/CAPF
fields and rollouts), ``search`` (lattice and schedule), ``optimise`` (SCP refinement,
catch-up), ``retime`` (Ruckig timing, retiming, simplification), ``verification``,
``pipeline`` (``plan``, batches), ``viz``, ``cli``.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .version import __version__

#: Public name -> the module that defines it.
_PUBLIC = {
    "BatchResult": "pipeline.batch", "BatchSettings": "pipeline.batch",
    "FieldOutcome": "pipeline.batch", "run_batch": "pipeline.batch",
    "CheckResult": "feasibility.check", "Problem": "feasibility.check",
    "check": "feasibility.check",
    "CompletenessResult": "feasibility.completeness", "predict": "feasibility.completeness",
    "SeekResult": "feasibility.seek", "SeekSettings": "feasibility.seek",
    "seek": "feasibility.seek",
    "FieldSettings": "potential.apf",
    "RolloutResult": "potential.rollout", "RolloutSettings": "potential.rollout",
    "rollout": "pipeline.rollout",
    "OutputError": "model.errors", "PlannerError": "model.errors",
    "ScenarioError": "model.errors", "SettingsError": "model.errors",
    "CommandTable": "io.export", "export_table": "io.formats", "read_commands": "io.export",
    "write_commands": "io.export",
    "JaegerSettings": "io.jaeger", "read_jaeger": "io.jaeger", "for_jaeger": "verification",
    "PRESETS": "model.generate", "GenerateSettings": "model.generate",
    "generate": "model.generate",
    "forward_kinematics": "model.geometry", "inverse_kinematics": "model.geometry",
    "tip_jacobian": "model.geometry",
    "NeighbourGraph": "model.neighbours", "neighbour_graph": "model.neighbours",
    "PlanResult": "pipeline.result", "PlanSettings": "pipeline.settings",
    "PlanStatus": "pipeline.result", "plan": "pipeline.plan", "write_plan": "pipeline.result",
    "NightResult": "pipeline.night", "plan_night": "pipeline.night",
    "write_night": "pipeline.night",
    "PortfolioSettings": "pipeline.settings", "WindowSettings": "pipeline.settings",
    "Strategy": "pipeline.strategy", "Outcome": "pipeline.strategy",
    "OutcomeStatus": "pipeline.strategy", "PlanProblem": "pipeline.strategy",
    "Unreached": "pipeline.result", "UnreachedReason": "pipeline.result",
    "FieldParameters": "model.scenario", "Fiducials": "model.scenario",
    "Positioners": "model.scenario", "RobotModel": "model.scenario",
    "Scenario": "model.scenario", "Targets": "model.scenario",
    "load_scenario": "io.scenario_file", "write_scenario": "io.scenario_file",
    "ScheduleResult": "search.settings", "ScheduleSettings": "search.settings",
    "schedule": "search.schedule",
    "ShortenSettings": "retime.shorten", "WarpSettings": "retime.warp",
    "CatchUpSettings": "optimise.catchup",
    "SimplifyResult": "retime.simplify", "SimplifySettings": "retime.simplify",
    "simplify": "retime.simplify",
    "PlotSettings": "viz.plot", "animate_plan": "viz.plot", "plot_field": "viz.plot",
    "VerifyResult": "verification", "VerifySettings": "verification",
    "verify": "verification",
}
#: ``planner.export(table, fmt, path)``: the CLI's ``export`` job.
_ALIASES = {"export": ("io.formats", "export_table")}

__all__ = [
    "BatchResult", "BatchSettings", "CatchUpSettings", "CheckResult", "CommandTable",
    "CompletenessResult", "Fiducials", "FieldOutcome", "FieldParameters", "FieldSettings",
    "GenerateSettings", "JaegerSettings", "NeighbourGraph", "NightResult", "Outcome",
    "OutcomeStatus",
    "OutputError",
    "PRESETS", "PlanProblem", "PlanResult", "PlanSettings", "PlanStatus", "PlannerError",
    "PlotSettings", "PortfolioSettings", "Positioners", "Problem",
    "RobotModel", "RolloutResult", "RolloutSettings", "Scenario", "ScenarioError",
    "ScheduleResult", "ScheduleSettings", "SeekResult", "SeekSettings", "SettingsError",
    "ShortenSettings", "SimplifyResult", "SimplifySettings", "Strategy", "Targets",
    "Unreached", "UnreachedReason", "VerifyResult", "VerifySettings", "WarpSettings",
    "WindowSettings", "__version__", "animate_plan", "check", "export",
    "export_table", "for_jaeger", "forward_kinematics", "generate", "inverse_kinematics",
    "load_scenario",
    "neighbour_graph", "plan", "plan_night", "plot_field", "predict", "read_commands",
    "read_jaeger", "rollout",
    "run_batch", "schedule", "seek", "simplify", "tip_jacobian", "verify", "write_commands",
    "write_night", "write_plan", "write_scenario",
]


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        module, attr = _PUBLIC[name], name
    elif name in _ALIASES:
        module, attr = _ALIASES[name]
    else:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC, *_ALIASES])


if TYPE_CHECKING:  # the names as a type checker sees them
    from .feasibility.check import CheckResult, Problem, check
    from .feasibility.completeness import CompletenessResult, predict
    from .feasibility.seek import SeekResult, SeekSettings, seek
    from .io.export import CommandTable, read_commands, write_commands
    from .io.formats import export_table
    from .io.jaeger import JaegerSettings, read_jaeger
    from .io.scenario_file import load_scenario, write_scenario
    from .model.errors import OutputError, PlannerError, ScenarioError, SettingsError
    from .model.generate import PRESETS, GenerateSettings, generate
    from .model.geometry import forward_kinematics, inverse_kinematics, tip_jacobian
    from .model.neighbours import NeighbourGraph, neighbour_graph
    from .model.scenario import (
        Fiducials,
        FieldParameters,
        Positioners,
        RobotModel,
        Scenario,
        Targets,
    )
    from .optimise.catchup_qp import CatchUpSettings
    from .pipeline.batch import BatchResult, BatchSettings, FieldOutcome, run_batch
    from .pipeline.plan import plan
    from .pipeline.result import PlanResult, PlanStatus, Unreached, UnreachedReason, write_plan
    from .pipeline.rollout import rollout
    from .pipeline.settings import PlanSettings, PortfolioSettings, WindowSettings
    from .pipeline.strategy import Outcome, OutcomeStatus, PlanProblem, Strategy
    from .potential.apf import FieldSettings
    from .potential.rollout import RolloutResult, RolloutSettings
    from .retime.shorten import ShortenSettings
    from .retime.simplify import SimplifyResult, SimplifySettings, simplify
    from .retime.warp import WarpSettings
    from .search.schedule import schedule
    from .search.settings import ScheduleResult, ScheduleSettings
    from .verification import VerifyResult, VerifySettings, for_jaeger, verify
    from .viz.plot import PlotSettings, animate_plan, plot_field
    export = export_table
