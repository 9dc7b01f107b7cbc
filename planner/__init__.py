"""fiberpos-planner: trajectory planning for robotic fiber positioners.

Units everywhere: mm, deg, s. The public API is listed in ``__all__``.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .batch import BatchResult, BatchSettings, FieldOutcome, run_batch
from .check import CheckResult, Problem, check
from .completeness import CompletenessResult, predict
from .fields import FieldSettings
from .errors import OutputError, PlannerError, ScenarioError, SettingsError
from .export import CommandTable, export_table, read_commands, write_commands
from .generate import PRESETS, GenerateSettings, generate
from .geometry import forward_kinematics, inverse_kinematics, tip_jacobian
from .neighbours import NeighbourGraph, neighbour_graph
from .plan import PlanResult, PlanSettings, PlanStatus, plan
from .rollout import RolloutResult, RolloutSettings, rollout
from .scenario import (FieldParameters, Fiducials, Positioners, RobotModel, Scenario, Targets,
                       load_scenario, write_scenario)
from .schedule import ScheduleResult, ScheduleSettings, schedule
from .seek import SeekResult, SeekSettings, seek
from .shorten import ShortenSettings
from .catchup import CatchUpSettings
from .simplify import SimplifyResult, SimplifySettings, simplify
from .plot import PlotSettings, animate_plan, plot_field
from .verify import VerifyResult, VerifySettings, verify
from .warp import WarpSettings

#: ``planner.export(table, fmt, path)``: the CLI's ``export`` job. (Like ``schedule``,
#: the name is the function; the module is ``sys.modules["planner.export"]``.)
export = export_table

__all__ = [
    "CheckResult", "CommandTable", "CompletenessResult", "PlanResult", "PlanSettings",
    "PlanStatus", "VerifyResult", "VerifySettings", "plan", "read_commands", "verify",
    "write_commands", "FieldParameters", "FieldSettings", "Fiducials",
    "GenerateSettings", "NeighbourGraph", "OutputError", "PRESETS", "PlannerError",
    "Positioners", "Problem", "RobotModel", "RolloutResult", "RolloutSettings", "Scenario",
    "ScenarioError", "SeekResult", "SeekSettings", "SettingsError", "Targets", "__version__",
    "check", "forward_kinematics", "generate", "inverse_kinematics", "load_scenario",
    "neighbour_graph", "predict", "rollout", "seek", "tip_jacobian", "write_scenario",
    "ScheduleResult", "ScheduleSettings", "schedule",
    "BatchResult", "BatchSettings", "FieldOutcome", "run_batch",
    "export", "export_table", "SimplifyResult", "SimplifySettings", "simplify",
    "PlotSettings", "animate_plan", "plot_field", "ShortenSettings", "WarpSettings",
    "CatchUpSettings",
]
