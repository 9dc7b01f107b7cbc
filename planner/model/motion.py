"""Time parameterisation with Ruckig (jerk-limited, rest to rest).

- :func:`min_durations` / :func:`lower_bound_s`: each positioner's time-optimal
  rest-to-rest move under its own velocity, acceleration and jerk limits (the
  slower of its two joints, each moving alone), and the largest of them: the
  physical lower bound on any plan's makespan.
- :func:`synchronous_segment`: a straight joint-space move of many positioners
  at once under one common time scaling (a Ruckig profile of the path
  parameter), so the configuration path is exactly the straight segment
  (collision-checked as a path, it stays collision-free in time) and all finish
  together.

Knots are the profile sampled every ``dt_s``; the secant velocities and the
spec's finite-difference accelerations of samples of a profile are averages of
its velocity and acceleration, so they stay within the limits used, which are
the motors' times ``limit_margin`` (room for the file's 6 decimals).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from .errors import PlannerError, SettingsError
from .scenario import Positioners


@dataclass(frozen=True)
class TimingSettings:
    """dt_s: knot spacing (s); limit_margin: fraction of each motor limit used."""

    dt_s: float = 0.05
    limit_margin: float = 0.995

    def __post_init__(self) -> None:
        if not self.dt_s > 0:
            raise SettingsError("dt_s", self.dt_s, "must be > 0")
        if not 0 < self.limit_margin <= 1:
            raise SettingsError("limit_margin", self.limit_margin, "must be in (0, 1]")


class TimingError(PlannerError):
    """Ruckig could not time-parameterise a move. Fields: ``result``, ``reason``."""

    def __init__(self, result: object, reason: str) -> None:
        self.result, self.reason = result, reason
        super().__init__(f"time parameterisation failed ({result}): {reason}")


def rest_to_rest(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
                  jmax: np.ndarray, sync: Synchronization) -> Trajectory:
    """Ruckig rest-to-rest trajectory over len(q0) DOFs (flat arrays, limits per DOF)."""
    dofs = len(q0)
    inp = InputParameter(dofs)
    inp.current_position, inp.target_position = list(map(float, q0)), list(map(float, q1))
    inp.current_velocity = inp.current_acceleration = [0.0] * dofs
    inp.target_velocity = inp.target_acceleration = [0.0] * dofs
    inp.max_velocity = list(map(float, vmax))
    inp.max_acceleration = list(map(float, amax))
    inp.max_jerk = list(map(float, jmax))
    inp.synchronization = sync
    trajectory = Trajectory(dofs)
    try:
        result = Ruckig(dofs).calculate(inp, trajectory)
    except RuntimeError as exc:  # RuckigError derives from RuntimeError
        raise TimingError("RuckigError", str(exc)) from exc
    if result != Result.Working:
        raise TimingError(result, "Ruckig did not return a trajectory")
    return trajectory


def min_durations(pos: Positioners, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """(N,) s: each positioner's time-optimal rest-to-rest move from q0 to q1
    (N, 2) deg at its full limits."""
    tr = rest_to_rest(np.ravel(q0), np.ravel(q1), pos.vmax.ravel(), pos.amax.ravel(),
                       pos.jmax.ravel(), Synchronization.No)
    return np.asarray(tr.independent_min_durations).reshape(pos.n, 2).max(axis=1)


def lower_bound_s(pos: Positioners, q0: np.ndarray, q1: np.ndarray) -> float:
    """The physical lower bound on the makespan: the slowest single move (s)."""
    return float(min_durations(pos, q0, q1).max(initial=0.0))


def synchronous_segment(pos: Positioners, q0: np.ndarray, q1: np.ndarray,
                        settings: TimingSettings) -> tuple[np.ndarray, np.ndarray]:
    """Straight joint-space move of every positioner from q0 to q1 (N, 2) deg under
    one common time scaling: returns knot times (T,) s from 0 and joints (T, N, 2).

    The path parameter s in [0, 1] is time-parameterised by Ruckig as one degree
    of freedom whose limits are the tightest of every joint's, divided by that
    joint's displacement, so q(t) = q0 + s(t) (q1 - q0) is exactly the straight
    segment and no joint exceeds its limits. (Ruckig's multi-DOF phase
    synchronisation was seen to leave the line by ~1 deg when joints' limits
    differ, so it is not used here.)"""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dq = np.abs(q1 - q0)
    moving = dq > 1e-12
    if not moving.any():
        return np.array([0.0]), q0[None].copy()
    m = settings.limit_margin

    def tightest(limit: np.ndarray) -> np.ndarray:
        return np.array([np.min(limit[moving] * m / dq[moving])])

    trajectory = rest_to_rest(np.zeros(1), np.ones(1), tightest(pos.vmax), tightest(pos.amax),
                               tightest(pos.jmax), Synchronization.Phase)
    duration = float(trajectory.duration)
    times = np.arange(0.0, duration, settings.dt_s)
    times = np.append(times[times < duration - 1e-9], duration)
    s_t = np.array([trajectory.at_time(float(t))[0][0] for t in times])
    s_t[0], s_t[-1] = 0.0, 1.0
    q = q0[None] + s_t[:, None, None] * (q1 - q0)[None]
    q[0], q[-1] = q0, q1  # exact ends (q0 + 1 (q1 - q0) may differ from q1 in the last bit)
    return times, q
