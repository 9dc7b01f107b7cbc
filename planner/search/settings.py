"""The schedule's settings (:class:`ScheduleSettings`) and result (:class:`ScheduleResult`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.errors import SettingsError
from ..workers import available_cores
from .lattice import LatticeSettings

#: The lattice of the searches that move late rows earlier at the end of a
#: schedule: pieces that may span the whole alpha range, starting every 0.5 s (a
#: long alpha move on a chain of short rest-to-rest pieces ends seconds late).
TIGHTEN_LATTICE = LatticeSettings(step_deg=30.0, reach=12, wait_steps=5, max_expansions=2000)


@dataclass(frozen=True)
class ScheduleSettings:
    """dt_s grid (s); margin_mm clearance kept at the samples (pairs that start or
    end closer keep that clearance instead); delay_step_s spacing of start delays;
    max_delays per family (delays spread over the slack); stretch: deadlines as
    multiples of the lower bound, tried in order; sweeps: iterations per stage per
    conflicted positioner; noise: chance of a random pick among non-worse motions;
    seed; limit_margin: fraction of the motor limits used; lattice: settings of
    the lattice search for positioners the families leave in conflict; workers:
    processes the plan's searches and refinements run in side by side (default:
    the cores available to this process; 1: none started; the plan is the same
    with any number); park_poses: park poses a park-and-pass move
    tries per pair and order (0: no such moves); tighten: the lattice of the
    searches that move late rows earlier at the end (see :func:`tighten_state`),
    tighten_rows of them at most (0: none); pair_moves: the pair and cluster
    moves after the lattice moves (see :func:`pair_and_cluster_moves`).

    The search's own numbers: first_look, the earliest-finishing motions a pick
    looks at first; fiducial_weight, the cost of a fiducial conflict in
    conflicting neighbours (a fiducial cannot move); pair_limit, the candidate
    combinations a pair move examines at most; cluster_size and cluster_orders,
    the positioners a cluster move re-plans together at most and the orders it
    tries; lattice_rounds, the rounds of lattice searches over the positioners
    still in conflict; tighten_hops, the neighbour hops around a conflict within
    which no row is moved earlier; park_step_deg and park_room_mm, the lattice
    spacing of park poses and the room they keep beyond the clearance needed;
    tile_size, the positioners per tile of a large field (tiles are scheduled on
    their own first); batch_min, the positioners in conflict from which the
    lattice searches of positioners alone go in batches of non-neighbours, each
    against the field as it was before its batch (side by side where there are
    workers: ``workers`` changes how fast a schedule comes, never what it is)."""

    dt_s: float = 0.1
    margin_mm: float = 0.1
    delay_step_s: float = 0.5
    max_delays: int = 16
    stretch: tuple[float, ...] = (1.0, 1.1, 1.2)
    sweeps: int = 3
    noise: float = 0.05
    seed: int = 0
    limit_margin: float = 0.995
    lattice: LatticeSettings = field(default_factory=LatticeSettings)
    workers: int = field(default_factory=available_cores)
    park_poses: int = 3
    tighten: LatticeSettings = TIGHTEN_LATTICE
    tighten_rows: int = 20
    pair_moves: bool = True
    first_look: int = 12
    fiducial_weight: float = 100.0
    pair_limit: int = 1600
    cluster_size: int = 6
    cluster_orders: int = 8
    lattice_rounds: int = 3
    tighten_hops: int = 1
    park_step_deg: float = 30.0
    park_room_mm: float = 0.5
    tile_size: int = 1000
    batch_min: int = 8

    def __post_init__(self) -> None:
        for name in ("dt_s", "delay_step_s", "limit_margin"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if self.margin_mm < 0:
            raise SettingsError("margin_mm", self.margin_mm, "must be >= 0")
        if not self.stretch or any(s < 1.0 for s in self.stretch) or \
                list(self.stretch) != sorted(self.stretch):
            raise SettingsError("stretch", self.stretch, "must be increasing factors >= 1")
        if self.park_poses < 0 or self.tighten_rows < 0:
            raise SettingsError("park_poses/tighten_rows", (self.park_poses, self.tighten_rows),
                                "must be >= 0")
        if self.workers < 1:
            raise SettingsError("workers", self.workers, "must be >= 1")
        if min(self.first_look, self.pair_limit, self.cluster_size, self.cluster_orders,
               self.lattice_rounds, self.tile_size) < 1 or self.tighten_hops < 0 \
                or not self.park_step_deg > 0 or self.park_room_mm < 0:
            raise SettingsError("schedule", self, "a search setting is out of its range")
        if self.max_delays < 1 or self.sweeps < 1:
            raise SettingsError("max_delays/sweeps", (self.max_delays, self.sweeps),
                                "must be >= 1")


@dataclass(frozen=True)
class ScheduleResult:
    """converged: no conflicts left; times (T,) s (grid, then the exact makespan);
    q (T, N, 2) deg; family (N,) picks; stretch: the deadline factor reached;
    iterations; conflicts: pairs still in conflict (P, 2 rows)."""

    converged: bool
    times: np.ndarray
    q: np.ndarray
    family: np.ndarray
    stretch: float
    iterations: int
    conflicts: np.ndarray
    #: Where the search stopped (its state and random generator), for ``resume``.
    continuation: tuple[SearchState, np.random.Generator] | None = field(
        default=None, repr=False, compare=False)

    def resumable(self) -> tuple[SearchState, np.random.Generator]:
        """The search's state and random generator where it stopped."""
        if self.continuation is None:
            raise ValueError("this schedule result holds no search state to go on from")
        return self.continuation


@dataclass
class SearchState:
    """The search's working arrays (mutable, private): q, elbow, tip (T, N, 2) of
    the current picks; conflict (P,) per pair; fid (N,) fiducial conflicts;
    count (N,) conflicts per positioner; family (N,); end_s (N,) exact end time
    of the last piece."""

    q: np.ndarray
    elbow: np.ndarray
    tip: np.ndarray
    conflict: np.ndarray
    fid: np.ndarray
    count: np.ndarray
    family: np.ndarray
    end_s: np.ndarray

    def grow(self, t_count: int) -> None:
        extra = t_count - len(self.q)
        if extra > 0:
            for name in ("q", "elbow", "tip"):
                a = getattr(self, name)
                setattr(self, name, np.concatenate([a, np.repeat(a[-1:], extra, axis=0)]))
