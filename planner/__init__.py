"""fiberpos-planner: trajectory planning for robotic fiber positioners.

Units everywhere: mm, deg, s. The public API is listed in ``__all__``.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .check import CheckResult, Problem, check
from .completeness import CompletenessResult, predict
from .fields import FieldSettings
from .errors import OutputError, PlannerError, ScenarioError, SettingsError
from .generate import PRESETS, GenerateSettings, generate
from .geometry import forward_kinematics, inverse_kinematics, tip_jacobian
from .neighbours import NeighbourGraph, neighbour_graph
from .rollout import RolloutResult, RolloutSettings, rollout
from .scenario import (FieldParameters, Fiducials, Positioners, RobotModel, Scenario, Targets,
                       load_scenario, write_scenario)
from .seek import SeekResult, SeekSettings, seek

__all__ = [
    "CheckResult", "CompletenessResult", "FieldParameters", "FieldSettings", "Fiducials",
    "GenerateSettings", "NeighbourGraph", "OutputError", "PRESETS", "PlannerError",
    "Positioners", "Problem", "RobotModel", "RolloutResult", "RolloutSettings", "Scenario",
    "ScenarioError", "SeekResult", "SeekSettings", "SettingsError", "Targets", "__version__",
    "check", "forward_kinematics", "generate", "inverse_kinematics", "load_scenario",
    "neighbour_graph", "predict", "rollout", "seek", "tip_jacobian", "write_scenario",
]
