"""fiberpos-planner: trajectory planning for robotic fiber positioners.

Units everywhere: mm, deg, s. The public API is listed in ``__all__``.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .check import CheckResult, Problem, check
from .errors import OutputError, PlannerError, ScenarioError, SettingsError
from .generate import PRESETS, GenerateSettings, generate
from .geometry import forward_kinematics, inverse_kinematics, tip_jacobian
from .neighbours import NeighbourGraph, neighbour_graph
from .scenario import (FieldParameters, Fiducials, Positioners, RobotModel, Scenario, Targets,
                       load_scenario, write_scenario)

__all__ = [
    "CheckResult", "FieldParameters", "Fiducials", "GenerateSettings", "NeighbourGraph",
    "OutputError", "PRESETS", "PlannerError", "Positioners", "Problem", "RobotModel",
    "Scenario", "ScenarioError", "SettingsError", "Targets", "__version__", "check",
    "forward_kinematics", "generate", "inverse_kinematics", "load_scenario",
    "neighbour_graph", "tip_jacobian", "write_scenario",
]
