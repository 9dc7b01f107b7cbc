"""Potential-field rollouts with the priority layer (Tao et al. 2018).

A fixed-step simulation, vectorised over positioners and neighbour pairs:

1. every positioner follows its field (:mod:`planner.fields`), velocities
   saturated to its joint limits, joints clipped to their ranges;
2. a *safety filter* holds back, for one step, any positioner whose move would
   bring two beta-arm capsules into contact (so sampled clearance stays >= 0);
3. the *priority layer* is a per-positioner state machine ACTIVE / YIELDING. A
   positioner is *stalled* when it is not at its goal and its tip error has not
   shrunk by ``stall_progress_mm`` over ``stall_window_s`` (this catches deadlock
   and oscillation alike). For every pair in the repulsive zone with a stalled
   member, the lower-priority positioner yields to the other: it moves aside,
   heading at full speed (still repelled by its neighbours) for a retreat pose
   with the beta arm folded and turned across the line from its base to the
   other's goal, and resumes once the positioner it yields to has converged
   (but not before ``yield_time_s``, and at the latest after ``max_yield_s``).
   Priority: the target's
   priority,
   then the larger remaining tip error, then the smaller id; positioners without
   a (reachable) target rank below all.

``init_rollout`` / ``step_rollout`` / ``run_rollout`` expose the state so a
rollout can be stepped, logged and tested; ``rollout`` does it all.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ..model.errors import SettingsError
from ..model.geometry import (
    DEG,
    forward_kinematics,
    pair_clearance,
    segment_distance,
    wrap_into_range,
)
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Scenario
from .apf import Field, FieldSettings, build_field, evaluate, goal_metric, joint_gain, saturate

ACTIVE, YIELDING = 0, 1
#: Priority given to positioners with no reachable target (below any target's).
NO_TARGET_PRIORITY = -1.0
#: Rounds of the safety filter per step before every mover is held.
_FILTER_ROUNDS = 8
#: Control laws: the paper's joint gradient, or the same field preconditioned by
#: the goal metric G^-1 (tip attraction: (J^T J + mu I)^-1 at the current pose).
#: A positive-definite preconditioner keeps every equilibrium of the field.
CONTROLS = ("preconditioned", "gradient")


class Status(str, Enum):
    """How a rollout ended."""

    CONVERGED = "converged"      # every targeted positioner within tolerance
    STALLED = "stalled"          # no unconverged positioner improved for give_up_s
    TIME_BUDGET = "time_budget"  # t_max_s reached


@dataclass(frozen=True)
class RolloutSettings:
    """Times in s, distances in mm. ``time_constant_s`` of the attraction near the
    goal; ``None`` = derived: with a capture radius rho, rho / (tip speed at the
    slower joint's vmax), so that the capped attraction moves at motor speed;
    without one, 0.5 s; never below 2 dt."""

    dt_s: float = 0.05
    t_max_s: float = 120.0
    converge_tol_mm: float = 0.1
    time_constant_s: float | None = None
    stall_window_s: float = 2.0
    stall_progress_mm: float = 0.05
    yield_time_s: float = 1.0
    max_yield_s: float = 20.0
    give_up_s: float = 30.0
    priority_layer: bool = True
    safety_filter: bool = True
    stop_when_converged: bool = True
    control: str = "preconditioned"

    def __post_init__(self) -> None:
        if self.control not in CONTROLS:
            raise SettingsError("control", self.control, f"choose one of {', '.join(CONTROLS)}")
        if self.time_constant_s is not None and not self.time_constant_s > 0:
            raise SettingsError("time_constant_s", self.time_constant_s, "must be > 0")
        for name in ("dt_s", "t_max_s", "converge_tol_mm", "stall_window_s",
                     "yield_time_s", "max_yield_s", "give_up_s"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if self.stall_progress_mm < 0:
            raise SettingsError("stall_progress_mm", self.stall_progress_mm, "must be >= 0")


@dataclass(frozen=True)
class RolloutProblem:
    """What a rollout needs. start (N, 2) deg; targeted (N,) bool: has a reachable
    target; priority (N,); gain (N,) deg^2/(mm^2 s); pairs (P, 2) for the
    safety filter and the zone test; zone (P,) mm: capsule distance below
    which a pair counts as in the repulsive zone."""

    field: Field
    start: np.ndarray
    targeted: np.ndarray
    priority: np.ndarray
    gain: np.ndarray
    zone: np.ndarray
    control: str = "preconditioned"


def build_rollout(scenario: Scenario, field_settings: FieldSettings,
                  settings: RolloutSettings, goal: np.ndarray,
                  targeted: np.ndarray | None = None,
                  graph: NeighbourGraph | None = None) -> RolloutProblem:
    """The rollout towards ``goal`` (N, 2) deg. ``targeted`` (N,) bool: the
    positioners attracted to a target (default: those whose goal is not their
    start); the others hold their goal at the lowest priority."""
    pos = scenario.positioners
    graph = graph or neighbour_graph(pos, scenario.fiducials)
    priority = np.full(scenario.n, NO_TARGET_PRIORITY)
    priority[scenario.targets.index] = scenario.targets.priority
    if targeted is None:
        targeted = np.any(np.abs(goal - scenario.start) > 1e-9, axis=1)
    priority[~targeted] = NO_TARGET_PRIORITY
    fld = build_field(pos, graph, goal, field_settings)
    tau = time_constant(fld, settings)
    if settings.control == "gradient":
        gain = joint_gain(pos, field_settings, tau)
    else:  # preconditioned: tip error decays as exp(-t / time_constant)
        gain = 1.0 / (2.0 * field_settings.lambda1 * tau)
    return RolloutProblem(field=fld, start=scenario.start.copy(), targeted=targeted,
                          priority=priority, gain=gain, zone=fld.D, control=settings.control)


#: Time constant (s) of the attraction when there is no capture radius.
DEFAULT_TIME_CONSTANT_S = 0.5


def time_constant(fld: Field, settings: RolloutSettings) -> np.ndarray:
    """(N,) s: the attraction's time constant near the goal (see RolloutSettings)."""
    pos = fld.pos
    if settings.time_constant_s is not None:
        tau = np.full(pos.n, settings.time_constant_s)
    elif np.all(np.isinf(fld.capture)):
        tau = np.full(pos.n, DEFAULT_TIME_CONSTANT_S)
    else:
        tip_speed = pos.vmax.min(axis=1) * DEG * pos.l_beta  # mm/s
        tau = fld.capture * fld.scale / tip_speed
    return np.maximum(tau, 2.0 * settings.dt_s)


def _velocity(problem: RolloutProblem, q: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Joint velocities (N, 2) deg/s from field forces g (N, 2) mm^2/deg."""
    u = -problem.gain[:, None] * g
    if problem.control == "gradient":
        return u
    fld = problem.field
    m = fld.metric if fld.settings.attraction == "joint" else goal_metric(fld.pos, q)
    return np.linalg.solve(m, u[:, :, None])[:, :, 0]


@dataclass
class RolloutState:
    """Mutable engine state (owned by the engine; read it, don't write it)."""

    t: float
    k: int
    q: np.ndarray                 # (N, 2) deg
    error: np.ndarray             # (N,) mm tip distance to goal
    mode: np.ndarray              # (N,) ACTIVE / YIELDING
    yield_since: np.ndarray       # (N,) s when the current yield began
    yield_to: np.ndarray          # (N,) row of the positioner yielded to (-1: none)
    yield_pose: np.ndarray        # (N, 2) deg: the retreat pose while yielding
    window_start: np.ndarray      # (N,) step at which the stall window (re)started
    history: np.ndarray           # (W, N) tip errors, ring buffer by step
    best: np.ndarray              # (N,) best error so far (mm)
    last_improve_t: np.ndarray    # (N,) s when best last dropped by stall_progress
    converged_since: np.ndarray   # (N,) s, NaN while outside tolerance
    yields: np.ndarray            # (N,) int
    held: int = 0                 # safety-filter interventions so far
    times: list[float] = field(default_factory=list)
    trajectory: list[np.ndarray] = field(default_factory=list)
    min_clearance: list[float] = field(default_factory=list)


def _tip_error(problem: RolloutProblem, q: np.ndarray) -> np.ndarray:
    _, tip = forward_kinematics(problem.field.pos, q)
    return np.linalg.norm(tip - problem.field.goal, axis=1)


def _clearance(problem: RolloutProblem, elbow: np.ndarray, tip: np.ndarray,
               pairs: np.ndarray | None = None, zone: np.ndarray | None = None) -> np.ndarray:
    """Capsule clearance (P,) mm, exact for pairs that may be in the repulsive
    zone, a lower bound for the others (which are certainly outside it)."""
    pos = problem.field.pos
    pairs = problem.field.pairs if pairs is None else pairs
    zone = problem.zone if zone is None else zone
    return pair_clearance(pos, elbow, tip, pairs,
                          exact_below=zone - pos.buffer[pairs[:, 0]] - pos.buffer[pairs[:, 1]])


def init_rollout(problem: RolloutProblem, settings: RolloutSettings) -> RolloutState:
    n = problem.start.shape[0]
    window = max(1, int(round(settings.stall_window_s / settings.dt_s)))
    err = _tip_error(problem, problem.start)
    tol = settings.converge_tol_mm
    state = RolloutState(
        t=0.0, k=0, q=problem.start.copy(), error=err, mode=np.zeros(n, np.int8),
        yield_since=np.zeros(n), yield_to=np.full(n, -1, np.int64),
        yield_pose=problem.start.copy(), window_start=np.zeros(n, np.int64),
        history=np.repeat(err[None], window, axis=0), best=err.copy(),
        last_improve_t=np.zeros(n), converged_since=np.where(err < tol, 0.0, np.nan),
        yields=np.zeros(n, np.int64))
    state.times.append(0.0)
    state.trajectory.append(state.q.copy())
    clear = _clearance(problem, *forward_kinematics(problem.field.pos, state.q))
    state.min_clearance.append(float(clear.min()) if len(clear) else np.inf)
    return state


def step_rollout(problem: RolloutProblem, settings: RolloutSettings,
                 state: RolloutState) -> None:
    """Advance ``state`` by one step of ``settings.dt_s``."""
    fld, pos, dt = problem.field, problem.field.pos, settings.dt_s
    ev = evaluate(fld, state.q)
    yielding = state.mode == YIELDING
    force = np.where(yielding[:, None], ev.repel, ev.total)
    u = _velocity(problem, state.q, force)
    if yielding.any():  # head for the retreat pose, still repelled
        u[yielding] += (state.yield_pose[yielding] - state.q[yielding]) / settings.dt_s
    u = saturate(u, pos.vmax)
    rng = pos.joint_range
    q_new = np.clip(state.q + u * dt, rng[:, :, 0], rng[:, :, 1])
    if settings.safety_filter:
        q_new, clear, held = _safety_filter(problem, state.q, q_new)
        state.held += held
    else:
        clear = _clearance(problem, *forward_kinematics(pos, q_new))
    state.q = q_new
    state.k += 1
    state.t = state.k * dt
    state.error = _tip_error(problem, q_new)
    _update_convergence(problem, settings, state)
    if settings.priority_layer:
        _priority_layer(problem, settings, state, clear)
    state.times.append(state.t)
    state.trajectory.append(q_new.copy())
    state.min_clearance.append(float(clear.min()) if len(clear) else np.inf)


def _safety_filter(problem: RolloutProblem, q_old: np.ndarray,
                   q_new: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Hold back the positioners whose own move would make two capsules touch.

    For a pair that would touch, each member's move is tried alone (the other at
    its old pose): a member whose move alone causes contact is held; where only
    the two moves together do, both are held. Repeats until no pair touches.
    Returns the filtered joints, the clearances there and how many were held."""
    pos, pairs = problem.field.pos, problem.field.pairs
    e_old, t_old = forward_kinematics(pos, q_old)
    e_new, t_new = forward_kinematics(pos, q_new)
    q, e, t = q_new.copy(), e_new.copy(), t_new.copy()
    clear = _clearance(problem, e, t)
    held = np.zeros(len(q), dtype=bool)
    for _ in range(_FILTER_ROUNDS):
        bad = np.flatnonzero(clear < 0.0)
        if not bad.size:
            return q, clear, int(held.sum())
        bp = pairs[bad]
        hold = np.zeros(len(q), dtype=bool)
        for side in (0, 1):
            m, o = bp[:, side], bp[:, 1 - side]
            alone = segment_distance(e_new[m], t_new[m], e_old[o], t_old[o]) \
                < pos.buffer[m] + pos.buffer[o]
            hold[m[alone]] = True
        neither = ~hold[bp[:, 0]] & ~hold[bp[:, 1]]
        hold[bp[neither].ravel()] = True
        hold &= ~held
        if not hold.any():
            break
        held |= hold
        q[hold], e[hold], t[hold] = q_old[hold], e_old[hold], t_old[hold]
        touched = np.flatnonzero(hold[pairs[:, 0]] | hold[pairs[:, 1]])
        clear[touched] = _clearance(problem, e, t, pairs[touched], problem.zone[touched])
    # Could not untangle in a few rounds: nobody moves this step.
    return q_old.copy(), _clearance(problem, e_old, t_old), len(q)


def _update_convergence(problem: RolloutProblem, settings: RolloutSettings,
                        state: RolloutState) -> None:
    inside = state.error < settings.converge_tol_mm
    state.converged_since = np.where(inside, np.where(np.isnan(state.converged_since),
                                                      state.t, state.converged_since), np.nan)
    improved = state.error < state.best - settings.stall_progress_mm
    state.best = np.where(improved, state.error, np.minimum(state.best, state.error))
    state.last_improve_t = np.where(improved | inside, state.t, state.last_improve_t)


def _priority_layer(problem: RolloutProblem, settings: RolloutSettings, state: RolloutState,
                    clear: np.ndarray) -> None:
    w = state.history.shape[0]
    old = state.history[state.k % w].copy()
    state.history[state.k % w] = state.error
    pos, pairs = problem.field.pos, problem.field.pairs
    in_zone = clear + pos.buffer[pairs[:, 0]] + pos.buffer[pairs[:, 1]] < problem.zone
    inside = state.error < settings.converge_tol_mm
    full_window = state.k - state.window_start >= w
    no_progress = full_window & (old - state.error < settings.stall_progress_mm)
    _release_yielders(settings, state, inside, no_progress)
    stalled = problem.targeted & ~inside & (state.mode == ACTIVE) & no_progress
    if not stalled.any():
        return
    cand = pairs[in_zone & (stalled[pairs[:, 0]] | stalled[pairs[:, 1]])]
    if not len(cand):
        return
    rank = _rank(problem, state)
    first_wins = rank[cand[:, 0]] > rank[cand[:, 1]]
    loser = np.where(first_wins, cand[:, 1], cand[:, 0])
    winner = np.where(first_wins, cand[:, 0], cand[:, 1])
    ok = (state.mode[loser] == ACTIVE) & (state.mode[winner] == ACTIVE)
    loser, winner = loser[ok], winner[ok]
    # A loser of several pairs yields to its highest-ranked winner.
    order = np.argsort(rank[winner])
    state.yield_to[loser[order]] = winner[order]
    loser = np.unique(loser)
    state.yield_pose[loser] = _retreat_pose(problem, state, loser, state.yield_to[loser])
    state.mode[loser] = YIELDING
    state.yield_since[loser] = state.t
    state.yields[loser] += 1
    state.window_start[np.unique(cand.ravel())] = state.k


def _retreat_pose(problem: RolloutProblem, state: RolloutState, loser: np.ndarray,
                  winner: np.ndarray) -> np.ndarray:
    """Where a yielder goes (K, 2) deg: beta folded to its maximum, alpha turned so
    the folded arm lies across the line from its base to the winner's goal (of
    the two perpendiculars, the one nearer in alpha), clipped to the ranges."""
    pos, goal = problem.field.pos, problem.field.goal
    towards = goal[winner] - pos.base[loser]
    heading = np.degrees(np.arctan2(towards[:, 1], towards[:, 0])) - pos.alpha_offset[loser]
    alpha_now = state.q[loser, 0]
    best = np.empty(len(loser))
    cost = np.full(len(loser), np.inf)
    for side in (90.0, -90.0):
        cand, ok = wrap_into_range(heading + side, pos.alpha_range[loser, 0],
                                   pos.alpha_range[loser, 1], alpha_now)
        c = np.where(ok, np.abs(cand - alpha_now), np.inf)
        better = c < cost
        best[better], cost[better] = cand[better], c[better]
    alpha = np.where(np.isfinite(cost), best, alpha_now)
    return np.column_stack([alpha, pos.fold_beta[loser]])


def _release_yielders(settings: RolloutSettings, state: RolloutState, inside: np.ndarray,
                      settled: np.ndarray) -> None:
    """A yielder resumes once the positioner it yields to has converged or settled
    (made no progress for a stall window: waiting longer would not help), but
    not before yield_time_s; at the latest after max_yield_s."""
    yielding = np.flatnonzero(state.mode == YIELDING)
    if not yielding.size:
        return
    age = state.t - state.yield_since[yielding]
    winner = state.yield_to[yielding]
    done = ((age >= settings.yield_time_s) & (inside[winner] | settled[winner])) \
        | (age >= settings.max_yield_s)
    rows = yielding[done]
    state.mode[rows] = ACTIVE
    state.yield_to[rows] = -1
    state.window_start[rows] = state.k


def _rank(problem: RolloutProblem, state: RolloutState) -> np.ndarray:
    """(N,) int: higher = higher priority (priority, then error, then smaller id)."""
    ids = problem.field.pos.ids
    order = np.lexsort((-ids, state.error, problem.priority))
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return rank


@dataclass(frozen=True)
class RolloutResult:
    """Outcome. times (T,) s; q (T, N, 2) deg; converged (N,) bool (targeted and
    within tolerance at the end); converged_time (N,) s when it last entered the
    tolerance (NaN if not converged); min_clearance (T,) mm smallest capsule
    clearance over all pairs at each step; yields (N,) times each yielded."""

    status: Status
    settings: RolloutSettings
    field_settings: FieldSettings
    times: np.ndarray
    q: np.ndarray
    targeted: np.ndarray
    converged: np.ndarray
    converged_time: np.ndarray
    final_error: np.ndarray
    min_clearance: np.ndarray
    yields: np.ndarray
    held: int
    wall_time_s: float

    @property
    def n_converged(self) -> int:
        return int(self.converged.sum())

    @property
    def n_targeted(self) -> int:
        return int(self.targeted.sum())

    @property
    def motion_time_s(self) -> float:
        """When the last targeted positioner converged; the stop time if any did not."""
        if self.converged[self.targeted].all():
            return float(np.nanmax(self.converged_time[self.targeted], initial=0.0))
        return float(self.times[-1])


def run_rollout(problem: RolloutProblem, settings: RolloutSettings,
                field_settings: FieldSettings | None = None) -> RolloutResult:
    t0 = time.perf_counter()
    state = init_rollout(problem, settings)
    n_steps = int(round(settings.t_max_s / settings.dt_s))
    status = Status.TIME_BUDGET
    tol = settings.converge_tol_mm
    for _ in range(n_steps):
        step_rollout(problem, settings, state)
        unconverged = problem.targeted & (state.error >= tol)
        if settings.stop_when_converged and not unconverged.any() \
                and not (state.mode == YIELDING).any():
            status = Status.CONVERGED
            break
        if unconverged.any() and np.all(state.t - state.last_improve_t[unconverged]
                                        >= settings.give_up_s):
            status = Status.STALLED
            break
    converged = problem.targeted & (state.error < tol)
    if status is Status.TIME_BUDGET and not (problem.targeted & ~converged).any():
        status = Status.CONVERGED
    return RolloutResult(
        status=status, settings=settings,
        field_settings=field_settings or problem.field.settings,
        times=np.asarray(state.times), q=np.asarray(state.trajectory),
        targeted=problem.targeted.copy(), converged=converged,
        converged_time=np.where(converged, state.converged_since, np.nan),
        final_error=state.error.copy(), min_clearance=np.asarray(state.min_clearance),
        yields=state.yields.copy(), held=state.held, wall_time_s=time.perf_counter() - t0)


def rollout_report(scenario: Scenario, result: RolloutResult) -> dict[str, object]:
    """The ``report.json`` document of a rollout (JSON-ready; NaN written as null)."""
    fs, st = result.field_settings, result.settings
    has_target = np.zeros(scenario.n, dtype=bool)
    has_target[scenario.targets.index] = True
    status = np.where(result.converged, "converged",
                      np.where(result.targeted, "not_converged",
                               np.where(has_target, "unreachable", "no_target")))
    per = [{"positioner": int(pid), "status": str(status[i]),
            "error_mm": round(float(result.final_error[i]), 6),
            "converged_time_s": (None if np.isnan(result.converged_time[i])
                                 else round(float(result.converged_time[i]), 6)),
            "yields": int(result.yields[i])}
           for i, pid in enumerate(scenario.positioners.ids)]
    return {
        "format": "fiberpos-rollout/1", "scenario": scenario.name, "status": result.status.value,
        "converged": result.n_converged, "targets": result.n_targeted,
        "motion_time_s": round(result.motion_time_s, 6),
        "wall_time_s": round(result.wall_time_s, 6), "steps": len(result.times) - 1,
        "min_clearance_mm": round(float(result.min_clearance.min()), 6),
        "safety_filter_holds": result.held,
        "parameters": {k: getattr(fs, k) for k in fs.__dataclass_fields__},
        "settings": {k: getattr(st, k) for k in st.__dataclass_fields__},
        "positioners": per,
    }
