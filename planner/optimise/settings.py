"""Settings and result of the SCP refinement."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.errors import SettingsError


@dataclass(frozen=True)
class RefineSettings:
    """margin_mm: clearance demanded beyond the buffers; near_mm: pairs closer than
    this (clearance) are constrained; trust_deg: per-iteration trust region;
    step_max_deg: joint motion allowed between knots; iterations per group."""

    margin_mm: float = 0.2
    near_mm: float = 3.0
    trust_deg: float = 15.0
    step_max_deg: float = 12.0
    iterations: int = 30
    warm_weight: float = 1e-3
    eps: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("margin_mm", "near_mm", "trust_deg", "step_max_deg", "eps"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")


@dataclass(frozen=True)
class RefineResult:
    """q (K, N, 2) deg: the refined field trajectory; ok: every group converged;
    groups: sizes; iterations: QPs solved; min_clearance_mm at knots/midpoints;
    clearance (2K - 1, P) mm of every neighbour pair there (see :func:`clearances`);
    widened: groups refined again with their neighbours."""

    q: np.ndarray
    ok: bool
    groups: tuple[int, ...]
    iterations: int
    min_clearance_mm: float
    wall_time_s: float
    clearance: np.ndarray | None = None
    widened: int = 0
