"""Settings and result of the SCP refinement."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.errors import SettingsError


@dataclass(frozen=True)
class RefineSettings:
    """margin_mm: clearance demanded beyond the buffers; near_mm: pairs closer than
    this (clearance) are constrained; trust_deg: per-iteration trust region;
    step_max_deg: joint motion allowed between knots; iterations per group;
    warm_weight: weight of the pull towards the warm start; eps: OSQP's tolerance;
    deep_eps: OSQP's tolerance for a QP linearised where the group is still deeper
    than stall_depth_mm in collision (its linearisation is far from the true
    clearance there, and the next QP corrects the step).

    slack_penalty: linear penalty per mm of violated linearised clearance of the
    slacks that keep every QP feasible. In a hasty window refinement, a group that
    may still be widened gives up after stall_patience QPs in a row that raise its
    worst clearance by less than stall_gain_mm, once that is within stall_depth_mm
    of contact (its widened group clears such a pair in a few QPs; deeper, crossed
    arms often sit at full overlap for many QPs before they come apart, so they
    keep going); a widened group gives up when still deeper than stall_depth_mm
    after wide_deep_patience QPs, a narrow one after narrow_deep_patience (unless
    no wider window comes after). widen_budget: groups a window refinement may
    widen in all; window_hops: the neighbour hops around the positioners in
    collision that a window's problem holds.

    The speed-up QPs (:mod:`planner.retime.speedup`): speedup_max_iter, OSQP's
    iterations per QP at most (a QP that fails leaves its group as it was);
    time_penalty and accel_penalty, the linear penalties of an interval's duration
    (in intervals at the step limit) in the slow-down and of a second difference
    beyond its limit (deg) in the smoothing (clearance comes first); slow_passes,
    the slow-down's passes over its groups; smooth_step_slack, the smoothing
    leaves alone positioners with steps beyond this many times their limit."""

    margin_mm: float = 0.2
    near_mm: float = 3.0
    trust_deg: float = 15.0
    step_max_deg: float = 12.0
    iterations: int = 30
    warm_weight: float = 1e-3
    eps: float = 1e-4
    deep_eps: float = 3e-2
    slack_penalty: float = 1e3
    stall_patience: int = 6
    stall_gain_mm: float = 0.01
    stall_depth_mm: float = 1.0
    wide_deep_patience: int = 16
    narrow_deep_patience: int = 25
    widen_budget: int = 8
    window_hops: int = 3
    speedup_max_iter: int = 4000
    time_penalty: float = 10.0
    accel_penalty: float = 10.0
    slow_passes: int = 2
    smooth_step_slack: float = 1.25

    def __post_init__(self) -> None:
        for name in ("margin_mm", "near_mm", "trust_deg", "step_max_deg", "eps", "deep_eps"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if min(self.stall_patience, self.wide_deep_patience, self.narrow_deep_patience) < 1 \
                or self.widen_budget < 0 or self.window_hops < 0 or self.slack_penalty <= 0:
            raise SettingsError("refine", self, "a stall or widening setting is out of range")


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
