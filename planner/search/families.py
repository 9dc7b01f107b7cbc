"""Motion families of the space-time schedule: each motion a chain of Ruckig
rest-to-rest pieces at the positioner's own limits, starting on the grid ``k * dt_s``
(see :mod:`planner.search.schedule`). :func:`build_profiles` times every piece of
every positioner once; :func:`motions` lists a positioner's motions that end by a
deadline; :func:`trajectories` samples them."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from ruckig import Synchronization

from ..model.kernels import motion_arms
from ..model.motion import rest_to_rest
from ..model.scenario import Positioners
from .settings import ScheduleSettings

#: Alpha offsets (deg) of the detours: unfold beside the goal, then turn onto it.
DETOURS_DEG = (30.0, -30.0, 60.0, -60.0)


#: Joint motion (deg) of the escapes: one joint first moves away from its goal.
ESCAPE_DEG = 20.0


#: Piece kinds, in the order of :class:`Profiles` rows: the straight line, one
#: joint to its goal, beta folding and unfolding; for each detour alpha to goal +
#: offset and back; for each escape (alpha, beta) the move away and the line on.
PIECES = (("line", "alpha", "beta", "fold", "unfold")
          + tuple(f"{w}{d:+g}" for d in DETOURS_DEG for w in ("alpha", "back"))
          + ("escape_alpha", "on_alpha", "escape_beta", "on_beta"))


LINE, ALPHA, BETA, FOLD, UNFOLD = range(5)


#: Rows of each detour's (alpha to goal + offset, back onto the goal).
DETOUR_ROWS = tuple((5 + 2 * k, 6 + 2 * k) for k in range(len(DETOURS_DEG)))


#: Rows of each escape's (move away, line on to the goal).
ESCAPE_ROWS = tuple((5 + 2 * len(DETOURS_DEG) + 2 * k, 6 + 2 * len(DETOURS_DEG) + 2 * k)
                    for k in range(2))


#: Motion families (the first is every positioner's initial pick).
FAMILIES = (("line", "alpha_first", "beta_first", "fold", "fold_first")
            + tuple(f"detour{d:+g}" for d in DETOURS_DEG) + ("escape_alpha", "escape_beta")
            + ("lattice",))


#: Family of a motion found by the lattice search (:mod:`planner.lattice`).
LATTICE = len(FAMILIES) - 1


#: Pieces that can run at once in one motion.
SLOTS = 4


@dataclass(frozen=True)
class Profiles:
    """Every positioner's pieces (rows of :data:`PIECES`), normalised and sampled:
    s (P, N, L) path parameter in [0, 1] at t = k dt_s after the piece starts (1
    from the last column on), or None: each row sampled when first asked for
    (:meth:`samples`, from ``limits``, the normalised velocity, acceleration and
    jerk limits (P N,) of each piece); steps (P, N) int grid steps after which
    the piece has ended; duration (P, N) s exact; delta (P, N, 2) deg added to
    the joints."""

    dt_s: float
    s: np.ndarray | None
    steps: np.ndarray
    duration: np.ndarray
    delta: np.ndarray
    limits: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    sampled: dict = field(default_factory=dict, repr=False, compare=False)
    motions: dict = field(default_factory=dict, repr=False, compare=False)

    def samples(self, i: int) -> np.ndarray:
        """(P, L_i) row i's pieces sampled as in ``s`` (L_i: until each has ended)."""
        if self.s is not None:
            return self.s[:, i]
        if i not in self.sampled:
            dofs = np.arange(len(self.steps)) * self.steps.shape[1] + i
            moving = self.duration[:, i] > 0
            if self.limits is None:
                raise ValueError("profiles without their limits cannot be sampled")
            vmax, amax, jmax = (lim[dofs] for lim in self.limits)
            tr = rest_to_rest(np.zeros(len(dofs)), moving.astype(float), vmax, amax, jmax,
                              Synchronization.No)
            self.sampled[i] = sampled_profile(tr, self.steps[:, i], moving, self.dt_s)
        return self.sampled[i]


@dataclass(frozen=True)
class Motions:
    """Candidate motions of one positioner: kind (K, SLOTS) piece rows (-1: none),
    start (K, SLOTS) grid steps, finish (K,) grid steps, family (K,) index into
    :data:`FAMILIES`."""

    kind: np.ndarray
    start: np.ndarray
    finish: np.ndarray
    family: np.ndarray


def build_profiles(pos: Positioners, start: np.ndarray, goal: np.ndarray,
                   dt_s: float, limit_margin: float, sample: bool = True) -> Profiles:
    """Ruckig profiles of every piece of every positioner (one Ruckig call);
    unless ``sample``, each row is sampled only when a search first asks for it
    (see :class:`Profiles`: the sampling of every row of a large field takes
    seconds, and a search that goes on from tiles moves few of them)."""
    delta = piece_deltas(pos, start, goal)                    # (P, N, 2)
    rows = len(delta)
    dq = np.abs(delta).reshape(-1, 2)
    moving = dq > 1e-9
    any_moving = moving.any(axis=1)

    def limit(lim: np.ndarray) -> np.ndarray:
        per_joint = np.where(moving, np.tile(lim, (rows, 1)) * limit_margin
                             / np.where(moving, dq, 1.0), np.inf)
        return np.where(any_moving, per_joint.min(axis=1), 1.0)

    limits = (limit(pos.vmax), limit(pos.amax), limit(pos.jmax))
    tr = rest_to_rest(np.zeros(len(dq)), any_moving.astype(float), *limits,
                       Synchronization.No)
    duration = np.where(any_moving, np.asarray(tr.independent_min_durations), 0.0)
    steps = np.ceil(duration / dt_s - 1e-9).astype(np.int64)
    n = pos.n
    s = sampled_profile(tr, steps, any_moving, dt_s).reshape(rows, n, -1) if sample else None
    return Profiles(dt_s, s, steps.reshape(rows, n), duration.reshape(rows, n), delta,
                    None if sample else limits)


def piece_deltas(pos: Positioners, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(P, N, 2) deg: what each piece of :data:`PIECES` adds to the joints."""
    fold_beta = pos.fold_beta
    zero = np.zeros(pos.n)

    def alpha(d: np.ndarray) -> np.ndarray:
        return np.column_stack([d, zero])

    def beta(d: np.ndarray) -> np.ndarray:
        return np.column_stack([zero, d])

    lo, hi = pos.alpha_range[:, 0], pos.alpha_range[:, 1]
    pieces = [goal - start, alpha(goal[:, 0] - start[:, 0]), beta(goal[:, 1] - start[:, 1]),
              beta(fold_beta - start[:, 1]), beta(goal[:, 1] - fold_beta)]
    for offset in DETOURS_DEG:
        beside = np.clip(goal[:, 0] + offset, lo, hi)
        pieces += [alpha(beside - start[:, 0]), alpha(goal[:, 0] - beside)]
    for j in range(2):  # escapes: joint j away from its goal first, then the line on
        rng = pos.joint_range[:, j]
        away = np.clip(start[:, j] - ESCAPE_DEG * np.sign(goal[:, j] - start[:, j]),
                       rng[:, 0], rng[:, 1])
        escape = start.copy()
        escape[:, j] = away
        pieces += [escape - start, goal - escape]
    return np.stack(pieces)


def sampled_profile(tr, steps: np.ndarray, moving: np.ndarray, dt_s: float) -> np.ndarray:
    """(D, L) the path parameters of the D DOFs of Ruckig trajectory ``tr`` (from
    0 to 1 where ``moving``, else resting at 0) at the grid steps, until each
    has ended after ``steps`` (D,) (then at its end)."""
    length = int(steps.max(initial=0)) + 2
    s = np.empty((len(steps), length))                                 # in place
    for k in range(length):
        s[:, k] = tr.at_time(k * dt_s)[0]
    np.clip(s, 0.0, 1.0, out=s)
    np.copyto(s, moving.astype(float)[:, None], where=np.arange(length)[None] >= steps[:, None])
    s[~moving] = 0.0
    return s


def start_delays(slack: int, step: int, count: int) -> np.ndarray:
    if slack < 0:
        return np.empty(0, dtype=np.int64)
    grid = np.arange(0, slack + 1, max(step, 1))
    if len(grid) > count:
        grid = np.unique(np.round(np.linspace(0, slack, count)).astype(np.int64))
    return grid


#: Candidate motion sets :func:`motions` keeps per profile (about 5 kB each) before
#: it starts again.
MOTIONS_KEPT = 20000


def motions(prof: Profiles, i: int, deadline: int, settings: ScheduleSettings) -> Motions:
    """Every candidate motion of positioner row i that ends by step ``deadline``
    (kept in ``prof``: a row is picked again and again at the same deadline)."""
    key = (i, deadline, settings.delay_step_s, settings.max_delays)
    kept = prof.motions.get(key)
    if kept is None:
        if len(prof.motions) >= MOTIONS_KEPT:
            prof.motions.clear()
        kept = prof.motions[key] = build_motions(prof, i, deadline, settings)
        for a in (kept.kind, kept.start, kept.finish, kept.family):
            a.setflags(write=False)          # shared from now on
    return kept


def build_motions(prof: Profiles, i: int, deadline: int, settings: ScheduleSettings) -> Motions:
    n = prof.steps[:, i]
    step = int(round(settings.delay_step_s / prof.dt_s))
    rows: list[tuple[tuple[int, ...], tuple[int, ...], int, int]] = []
    Stage = tuple[int, tuple[tuple[int, int], ...], int, tuple[tuple[int, int], ...]]
    for d in start_delays(deadline - n[LINE], step, settings.max_delays):
        rows.append(((LINE,), (d,), d + n[LINE], 0))
    for fam, (a, b) in ((1, (ALPHA, BETA)), (2, (BETA, ALPHA))):
        if n[a] == 0 or n[b] == 0:
            continue  # one joint only: the same as the line
        for d in start_delays(deadline - n[a] - n[b], step, settings.max_delays):
            rows.append(((a, b), (d, d + n[a]), d + n[a] + n[b], fam))
    side = max(2, int(np.sqrt(settings.max_delays)))
    # (family, pieces from d with their lags, time they take, pieces after the
    # wait w with their lags)
    staged: list[Stage] = [(3, ((FOLD, 0), (ALPHA, 0)), max(n[FOLD], n[ALPHA]), ((UNFOLD, 0),))]
    if n[FOLD] and n[ALPHA]:
        staged.append((4, ((FOLD, 0), (ALPHA, n[FOLD])), n[FOLD] + n[ALPHA], ((UNFOLD, 0),)))
    for k, (out, back) in enumerate(DETOUR_ROWS):
        if n[out] and n[back]:
            staged.append((5 + k, ((FOLD, 0), (out, 0)), max(n[FOLD], n[out]),
                           ((UNFOLD, 0), (back, n[UNFOLD]))))
    for k, (away, on) in enumerate(ESCAPE_ROWS):
        if n[away]:
            staged.append((5 + len(DETOUR_ROWS) + k, ((away, 0),), n[away], ((on, 0),)))
    for fam, first, out, last in staged:
        tail = max(lag + n[row] for row, lag in last)
        pieces = tuple(r for r, _ in first + last)
        slack = deadline - out - tail
        for d in start_delays(slack, step, side):
            for w in start_delays(slack - d, step, side):
                t_last = d + out + w
                starts = tuple(d + lag for _, lag in first) + tuple(t_last + lag
                                                                     for _, lag in last)
                rows.append((pieces, starts, t_last + tail, fam))
    kind = np.full((len(rows), SLOTS), -1, dtype=np.int64)
    start = np.zeros((len(rows), SLOTS), dtype=np.int64)
    for r, (kinds, steps, _, _) in enumerate(rows):
        kind[r, :len(kinds)], start[r, :len(steps)] = kinds, steps
    return Motions(kind, start, np.array([r[2] for r in rows], dtype=np.int64),
                   np.array([r[3] for r in rows], dtype=np.int64))


def trajectories(prof: Profiles, pos: Positioners, i: int, q0: np.ndarray, m: Motions,
                 t_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidate motions of row i sampled at steps 0..T-1: joints (K, T, 2)
    deg, elbows and tips (K, T, 2) mm (:func:`planner.kernels.motion_arms`)."""
    return motion_arms(prof.samples(i), prof.delta[:, i], np.asarray(q0, float), m.kind,
                       m.start, t_count, pos.joint_range[i, :, 0], pos.joint_range[i, :, 1],
                       pos.base[i], float(pos.alpha_offset[i]), float(pos.l_alpha[i]),
                       float(pos.l_beta[i]))
