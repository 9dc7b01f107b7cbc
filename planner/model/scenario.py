"""The scenario model: the robots, their targets, the fiducials and the field
parameters, as frozen dataclasses (units: mm, deg, s). Files are read and written by
:mod:`planner.io.scenario_file`, which validates everything once, at the boundary.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FORMAT = "fiberpos-scenario/1"
#: Largest magnitude a joint-range end may have (deg).
RANGE_LIMIT_DEG = 360.0
#: Tolerance on joint ranges when checking start poses (deg).
RANGE_TOL_DEG = 1e-9
#: A target's explicit (alpha, beta) must put the tip this close to its x, y (mm).
TARGET_POSE_TOL_MM = 0.01

#: Scalar robot keys that must be > 0, in file order.
ROBOT_POSITIVE_KEYS = (
    "l_alpha", "l_beta", "collision_buffer",
    "alpha_vmax", "beta_vmax", "alpha_amax", "beta_amax", "alpha_jmax", "beta_jmax",
)
ROBOT_RANGE_KEYS = ("alpha_range", "beta_range")
#: Optional robot keys: the stowed pose's beta and the alpha the instrument parks at.
ROBOT_FOLD_KEYS = ("fold_beta", "fold_alpha")
ROBOT_KEYS = ROBOT_POSITIVE_KEYS + ROBOT_RANGE_KEYS + ROBOT_FOLD_KEYS


def default_fold_beta(beta_range: np.ndarray) -> np.ndarray:
    """(N,) deg: the beta within each ``beta_range`` (N, 2) nearest 180 (the arm folded
    back over its alpha arm), the fold of a robot that names none."""
    return np.clip(180.0, beta_range[:, 0], beta_range[:, 1])


@dataclass(frozen=True)
class RobotModel:
    """The scenario's default robot (``robot`` block). Lengths mm, angles deg,
    speeds deg/s, accelerations deg/s^2, jerks deg/s^3."""

    l_alpha: float
    l_beta: float
    collision_buffer: float
    alpha_vmax: float
    beta_vmax: float
    alpha_amax: float
    beta_amax: float
    alpha_jmax: float
    beta_jmax: float
    alpha_range: tuple[float, float] = (0.0, 360.0)
    beta_range: tuple[float, float] = (0.0, 180.0)
    fold_beta: float | None = None
    fold_alpha: float | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in ROBOT_POSITIVE_KEYS}
        out.update({k: list(getattr(self, k)) for k in ROBOT_RANGE_KEYS})
        out.update({k: getattr(self, k) for k in ROBOT_FOLD_KEYS
                    if getattr(self, k) is not None})
        return out


@dataclass(frozen=True)
class Positioners:
    """Per-positioner arrays after robot overrides; N rows in file order.

    ids (N,) int; base (N, 2) mm; alpha_offset (N,) deg; l_alpha, l_beta,
    buffer (N,) mm; alpha_range, beta_range (N, 2) deg as [min, max];
    vmax (N, 2) deg/s, amax (N, 2) deg/s^2, jmax (N, 2) deg/s^3, columns
    [alpha, beta]; fold_beta (N,) deg, the beta of each robot's stowed pose (default:
    within its range, nearest 180); fold_alpha (N,) deg, the alpha it parks at (NaN:
    any alpha in range is a fold); disabled (N,) bool, True for a robot that cannot
    move (it holds its start pose, as an obstacle).
    """

    ids: np.ndarray
    base: np.ndarray
    alpha_offset: np.ndarray
    l_alpha: np.ndarray
    l_beta: np.ndarray
    buffer: np.ndarray
    alpha_range: np.ndarray
    beta_range: np.ndarray
    vmax: np.ndarray
    amax: np.ndarray
    jmax: np.ndarray
    fold_beta: np.ndarray = None  # type: ignore[assignment]  # (filled in below)
    fold_alpha: np.ndarray = None  # type: ignore[assignment]
    disabled: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = len(self.ids)
        if self.disabled is None:
            object.__setattr__(self, "disabled", np.zeros(n, dtype=bool))
        if self.disabled.shape != (n,) or self.disabled.dtype != bool:
            raise ValueError(f"Positioners.disabled must be a bool array of shape ({n},)")
        if self.fold_beta is None:
            object.__setattr__(self, "fold_beta", default_fold_beta(self.beta_range))
        if self.fold_alpha is None:
            object.__setattr__(self, "fold_alpha", np.full(n, np.nan))
        for name in ("alpha_offset", "l_alpha", "l_beta", "buffer", "fold_beta", "fold_alpha"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"Positioners.{name} must have shape ({n},)")
        for name in ("base", "alpha_range", "beta_range", "vmax", "amax", "jmax"):
            if getattr(self, name).shape != (n, 2):
                raise ValueError(f"Positioners.{name} must have shape ({n}, 2)")

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def reach(self) -> np.ndarray:
        """(N,) mm: farthest a tip can be from its base."""
        return self.l_alpha + self.l_beta

    @property
    def joint_range(self) -> np.ndarray:
        """(N, 2, 2) deg: ``[i, joint, (min, max)]`` with joints (alpha, beta)."""
        return np.stack([self.alpha_range, self.beta_range], axis=1)

    @property
    def folded_start(self) -> np.ndarray:
        """(N, 2) deg: each robot stowed, alpha at its park angle (else its range's
        minimum)."""
        alpha = np.where(np.isnan(self.fold_alpha), self.alpha_range[:, 0], self.fold_alpha)
        return np.column_stack([alpha, self.fold_beta])

    def subset(self, index: np.ndarray) -> Positioners:
        """The rows ``index`` (an int array or a boolean mask)."""
        return Positioners(**{k: getattr(self, k)[index] for k in self.__dataclass_fields__})


@dataclass(frozen=True)
class Targets:
    """M targets. index (M,) row of the positioner in :class:`Positioners`;
    xy (M, 2) mm; priority (M,); pose (M, 2) deg, NaN where the file gives none."""

    index: np.ndarray
    xy: np.ndarray
    priority: np.ndarray
    pose: np.ndarray

    @property
    def m(self) -> int:
        return len(self.index)


@dataclass(frozen=True)
class Fiducials:
    """F fixed obstacles: xy (F, 2) mm, radius (F,) mm."""

    xy: np.ndarray
    radius: np.ndarray

    @property
    def f(self) -> int:
        return len(self.radius)


@dataclass(frozen=True)
class FieldParameters:
    """Potential-field weights; ``D`` activation and ``d`` safety radius (mm),
    ``None`` = derived from the robot model by the field stage."""

    lambda1: float = 1.0
    lambda2: float = 0.05
    lambda3: float = 0.03
    D: float | None = None
    d: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``start`` is (N, 2) deg, columns (alpha, beta)."""

    name: str
    robot: RobotModel
    positioners: Positioners
    start: np.ndarray
    targets: Targets
    fiducials: Fiducials
    parameters: FieldParameters = field(default_factory=FieldParameters)
    notes: str = ""
    source: str | None = None

    @property
    def n(self) -> int:
        return self.positioners.n

    def subset(self, rows: np.ndarray, name: str | None = None) -> Scenario:
        """The positioners ``rows`` (sorted int array) with their targets; fiducials kept."""
        rows = np.asarray(rows, dtype=np.int64)
        new_index = np.full(self.n, -1, dtype=np.int64)
        new_index[rows] = np.arange(len(rows))
        keep = new_index[self.targets.index] >= 0
        t = self.targets
        targets = Targets(index=new_index[t.index[keep]], xy=t.xy[keep],
                          priority=t.priority[keep], pose=t.pose[keep])
        return Scenario(name=name or self.name, robot=self.robot,
                        positioners=self.positioners.subset(rows), start=self.start[rows],
                        targets=targets, fiducials=self.fiducials, parameters=self.parameters,
                        notes=self.notes, source=self.source)

    def target_row(self) -> np.ndarray:
        """(N,) int: the target row of each positioner, -1 where it has none."""
        row = np.full(self.n, -1, dtype=np.int64)
        row[self.targets.index] = np.arange(self.targets.m)
        return row


