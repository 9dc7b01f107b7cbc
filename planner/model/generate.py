"""Generated scenarios: hexagonal focal planes with real instruments' robot models.

``generate(GenerateSettings(...))`` builds a round hexagonal field of N positioners
with collision-free start poses and random feasible targets (collision-free end
poses). Every random choice comes from ``numpy.random.default_rng(seed)``.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from .errors import SettingsError
from .geometry import fiducial_clearance, forward_kinematics, inverse_kinematics, pair_clearance
from .neighbours import NeighbourGraph, neighbour_graph
from .scenario import (
    Fiducials,
    FieldParameters,
    Positioners,
    RobotModel,
    Scenario,
    Targets,
    default_fold_beta,
)

#: Clearance (mm) kept between generated poses, so that rounding to 6 decimals
#: in the file cannot turn a near-miss into a collision.
GEN_CLEARANCE_MM = 0.01
#: Targets are drawn this far (mm) inside the reachable annulus.
GEN_REACH_MARGIN_MM = 1e-3
#: Resampling rounds before giving up on a colliding pose.
GEN_MAX_ROUNDS = 500
#: Decimals written for generated coordinates and angles.
GEN_DECIMALS = 6


@dataclass(frozen=True)
class Preset:
    """A robot model on a hexagonal grid of ``pitch`` mm (sources: shared/design.md)."""

    name: str
    pitch: float
    robot: RobotModel
    description: str


def _robot(la: float, lb: float, buffer: float, va: float, vb: float, amax: float,
           jmax: float) -> RobotModel:
    return RobotModel(l_alpha=la, l_beta=lb, collision_buffer=buffer, alpha_vmax=va,
                      beta_vmax=vb, alpha_amax=amax, beta_amax=amax, alpha_jmax=jmax,
                      beta_jmax=jmax, alpha_range=(0.0, 360.0), beta_range=(0.0, 180.0))


# Speeds are the instruments' where published (SDSS-V 12 deg/s production; MOONS
# alpha 16.7, beta 22.5 deg/s; DESI ~176 deg/s); accelerations and jerks are ours,
# chosen so that a joint reaches full speed in about half a second.
PRESETS: dict[str, Preset] = {
    "sdss5": Preset("sdss5", 22.4, _robot(7.4, 15.0, 2.0, 12.0, 12.0, 24.0, 96.0),
                    "SDSS-V (kaiju/jaeger): 22.4 mm pitch, 2.0 mm buffer, 12 deg/s"),
    "moons": Preset("moons", 25.0, _robot(8.0, 17.0, 2.5, 16.7, 22.5, 45.0, 180.0),
                    "MOONS: 25 mm pitch, beta arm 4 mm wide + 0.5 mm safety"),
    "desi": Preset("desi", 10.4, _robot(3.0, 3.0, 0.6, 176.0, 176.0, 350.0, 1400.0),
                   "DESI: 10.4 mm pitch, 3 + 3 mm arms, ~176 deg/s"),
    "pfs": Preset("pfs", 8.0, _robot(2.375, 2.375, 1.0, 30.0, 30.0, 60.0, 240.0),
                  "Subaru PFS (Cobra): 8 mm pitch, phi-link capsule radius 1.0 mm"),
    "sdss5-wok": Preset("sdss5-wok", 22.4,
                        RobotModel(l_alpha=7.4, l_beta=15.0, collision_buffer=1.5,
                                   alpha_vmax=12.0, beta_vmax=12.0, alpha_amax=24.0,
                                   beta_amax=24.0, alpha_jmax=96.0, beta_jmax=96.0,
                                   alpha_range=(0.0, 360.0), beta_range=(0.0, 360.0)),
                        "SDSS-V as built (kaiju's conventions): beta range [0, 360] (360 is "
                        "the arm extended), 1.5 mm buffer, 12 deg/s, fold at beta 180"),
    "nextgen": Preset("nextgen", 6.2,
                      _robot(7.4 * 6.2 / 22.4, 15.0 * 6.2 / 22.4, 2.0 * 6.2 / 22.4,
                             30.0, 30.0, 60.0, 240.0),
                      "next generation (Spec-S5, MegaMapper): 6.2 mm pitch, SDSS-V "
                      "arm proportions scaled to the pitch"),
}


@dataclass(frozen=True)
class GenerateSettings:
    """preset: a key of :data:`PRESETS`; n positioners; seed; start 'folded'
    (alpha at its range minimum, beta at the model's fold) or 'random'
    (collision-free); fill: fraction of positioners given a target, in (0, 1];
    vary: a calibrated model per positioner, as real instruments have: arm lengths
    and buffers within ``vary`` (a fraction) of the preset's, speeds, accelerations
    and jerks within twice that, an alpha offset within 10 deg, and beta ranges mixed
    between [0, 180], [-10, 190] and [0, 360] (0: every positioner the preset's model);
    fiducials: fixed fiducials of ``fiducial_radius_mm`` placed at the centres of
    triangles of bases (as on SDSS-V's wok), which start and end poses keep clear of;
    disabled: the fraction of positioners stuck (``"disabled": true``) at random
    collision-free poses, without targets (the others' end poses keep clear of them)."""

    preset: str
    n: int
    seed: int = 0
    start: str = "folded"
    fill: float = 1.0
    name: str | None = None
    vary: float = 0.0
    fiducials: int = 0
    fiducial_radius_mm: float = 1.5
    disabled: float = 0.0

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise SettingsError("preset", self.preset, f"choose one of {', '.join(PRESETS)}")
        if self.n < 1:
            raise SettingsError("n", self.n, "need at least one positioner")
        if self.start not in ("folded", "random"):
            raise SettingsError("start", self.start, "choose 'folded' or 'random'")
        if not 0.0 < self.fill <= 1.0:
            raise SettingsError("fill", self.fill, "must be in (0, 1]")
        if not 0.0 <= self.vary <= 0.2:
            raise SettingsError("vary", self.vary, "must be in [0, 0.2]")
        if self.fiducials < 0 or not self.fiducial_radius_mm > 0:
            raise SettingsError("fiducials", self.fiducials, "need a count >= 0, a radius > 0")
        if not 0.0 <= self.disabled < 1.0:
            raise SettingsError("disabled", self.disabled, "must be in [0, 1)")


def hex_layout(n: int, pitch: float) -> np.ndarray:
    """(n, 2) mm: the n hexagonal-lattice sites nearest the origin (ties by angle)."""
    k = int(np.ceil(np.sqrt(n))) + 2
    i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
    xy = np.stack([i + 0.5 * j, j * np.sqrt(3) / 2], axis=-1).reshape(-1, 2) * pitch
    r = np.round(np.hypot(xy[:, 0], xy[:, 1]) / pitch, 9)
    angle = np.round(np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * np.pi), 9)
    order = np.lexsort((angle, r))
    return np.round(xy[order[:n]], GEN_DECIMALS) + 0.0


def positioners_for(preset: Preset, base: np.ndarray) -> Positioners:
    """Positioners of one robot model at bases (N, 2) mm, ids 0..N-1."""
    n = len(base)
    rb = preset.robot

    def col(v: float) -> np.ndarray:
        return np.full(n, float(v))

    def pair(a: float, b: float) -> np.ndarray:
        return np.tile([float(a), float(b)], (n, 1))

    return Positioners(ids=np.arange(n, dtype=np.int64), base=base, alpha_offset=col(0.0),
                       l_alpha=col(rb.l_alpha), l_beta=col(rb.l_beta),
                       buffer=col(rb.collision_buffer), alpha_range=pair(*rb.alpha_range),
                       beta_range=pair(*rb.beta_range), vmax=pair(rb.alpha_vmax, rb.beta_vmax),
                       amax=pair(rb.alpha_amax, rb.beta_amax),
                       jmax=pair(rb.alpha_jmax, rb.beta_jmax))


def generate(settings: GenerateSettings) -> Scenario:
    """A generated scenario; raises :class:`SettingsError` if no collision-free
    poses are found within :data:`GEN_MAX_ROUNDS` resampling rounds."""
    preset = PRESETS[settings.preset]
    rng = np.random.default_rng(settings.seed)
    pos = positioners_for(preset, hex_layout(settings.n, preset.pitch))
    if settings.vary:
        pos = varied(pos, settings.vary, rng)
    fiducials = fiducials_between(pos.base, preset.pitch, settings.fiducials,
                                  settings.fiducial_radius_mm, rng)
    graph = neighbour_graph(pos, fiducials, margin=GEN_CLEARANCE_MM)
    folded = pos.folded_start
    if settings.start == "folded":
        start = folded
    else:
        start = _resolve(pos, graph, fiducials, _random_poses(pos, rng), np.ones(pos.n, bool),
                         lambda idx: _random_poses(pos.subset(idx), rng), "start")
    stuck = np.zeros(pos.n, dtype=bool)
    if settings.disabled:
        stuck[rng.choice(pos.n, size=int(round(settings.disabled * pos.n)), replace=False)] = True
        start = start.copy()
        start[stuck] = _random_poses(pos.subset(stuck), rng)
        start = _resolve(pos, graph, fiducials, start, stuck,
                         lambda idx: _random_poses(pos.subset(idx), rng), "stuck")
        pos = replace(pos, disabled=stuck)
    start = np.round(start, GEN_DECIMALS)
    free = np.flatnonzero(~stuck)
    n_targets = min(len(free), max(1, int(round(settings.fill * pos.n))))
    chosen = np.sort(rng.choice(free, size=n_targets, replace=False))
    mask = np.zeros(pos.n, dtype=bool)
    mask[chosen] = True
    end = start.copy()
    end[chosen] = _random_target_poses(pos.subset(chosen), rng)
    end = _resolve(pos, graph, fiducials, end, mask,
                   lambda idx: _random_target_poses(pos.subset(idx), rng), "target")
    _, tip = forward_kinematics(pos, end)
    targets = Targets(index=chosen, xy=np.round(tip[chosen], GEN_DECIMALS),
                      priority=np.ones(n_targets), pose=np.full((n_targets, 2), np.nan))
    name = settings.name or f"{preset.name}-{settings.n}-s{settings.seed}"
    notes = (f"generated: preset={preset.name} n={settings.n} seed={settings.seed} "
             f"start={settings.start} fill={settings.fill:g} vary={settings.vary:g}"
             + (f" disabled={settings.disabled:g}" if settings.disabled else ""))
    return Scenario(name=name, robot=preset.robot, positioners=pos, start=start,
                    targets=targets, fiducials=fiducials,
                    parameters=FieldParameters(), notes=notes)


#: Beta ranges a varied field mixes (deg).
VARIED_BETA_RANGES = ((0.0, 180.0), (-10.0, 190.0), (0.0, 360.0))


def varied(pos: Positioners, spread: float, rng: np.random.Generator) -> Positioners:
    """``pos`` with a calibrated model per positioner (see ``GenerateSettings.vary``)."""
    n = pos.n

    def scale(values: np.ndarray, width: float) -> np.ndarray:
        shape = (n,) + values.shape[1:]
        return np.round(values * (1.0 + rng.uniform(-width, width, shape)), 4)

    ranges = np.array(VARIED_BETA_RANGES)[rng.integers(len(VARIED_BETA_RANGES), size=n)]
    return replace(pos, l_alpha=scale(pos.l_alpha, spread), l_beta=scale(pos.l_beta, spread),
                   buffer=scale(pos.buffer, spread),
                   alpha_offset=np.round(rng.uniform(-10.0, 10.0, n), 4),
                   beta_range=ranges, fold_beta=default_fold_beta(ranges),
                   vmax=scale(pos.vmax, 2 * spread),
                   amax=scale(pos.amax, 2 * spread), jmax=scale(pos.jmax, 2 * spread))


def _random_poses(pos: Positioners, rng: np.random.Generator) -> np.ndarray:
    lo, hi = pos.joint_range[:, :, 0], pos.joint_range[:, :, 1]
    return lo + rng.random((pos.n, 2)) * (hi - lo)


def _random_target_poses(pos: Positioners, rng: np.random.Generator) -> np.ndarray:
    """Poses whose tips are uniform over the reachable annulus (area-uniform)."""
    r_in = np.abs(pos.l_alpha - pos.l_beta) + GEN_REACH_MARGIN_MM
    r_out = pos.l_alpha + pos.l_beta - GEN_REACH_MARGIN_MM
    r = np.sqrt(r_in**2 + rng.random(pos.n) * (r_out**2 - r_in**2))
    phi = rng.random(pos.n) * 2 * np.pi
    xy = pos.base + r[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
    ik = inverse_kinematics(pos, xy)
    branch = np.where(ik.allowed[:, 0], 0, 1)
    q = ik.q[np.arange(pos.n), branch]
    bad = ~ik.reachable
    if bad.any():  # no branch fits the ranges: draw again for those
        q[bad] = _random_target_poses(pos.subset(bad), rng)
    return q


def fiducials_between(base: np.ndarray, pitch: float, count: int, radius: float,
                      rng: np.random.Generator) -> Fiducials:
    """``count`` fiducials of ``radius`` mm at the centres of distinct triangles of
    neighbouring bases (N, 2) mm of a hexagonal grid of ``pitch`` mm."""
    if count == 0 or len(base) < 3:
        return Fiducials(np.empty((0, 2)), np.empty(0))
    up = np.array([0.5 * pitch, pitch / (2 * np.sqrt(3))])       # centre above a base
    down = np.array([0.5 * pitch, -pitch / (2 * np.sqrt(3))])
    centres = np.concatenate([base + up, base + down])
    # keep centres that lie inside the field (three bases around them, at pitch / sqrt 3)
    around = cKDTree(base).query_ball_point(centres, 0.6 * pitch, return_length=True)
    inside = around == 3
    centres = np.unique(np.round(centres[inside], GEN_DECIMALS), axis=0)
    pick = rng.choice(len(centres), size=min(count, len(centres)), replace=False)
    xy = centres[np.sort(pick)]
    return Fiducials(xy, np.full(len(xy), float(radius)))


def _resolve(pos: Positioners, graph: NeighbourGraph, fiducials: Fiducials, q: np.ndarray,
             movable: np.ndarray, redraw: Callable[[np.ndarray], np.ndarray], what: str
             ) -> np.ndarray:
    """Redraw the movable positioners involved in collisions (with each other or a
    fiducial) until none remain."""
    q = q.copy()
    for _ in range(GEN_MAX_ROUNDS):
        elbow, tip = forward_kinematics(pos, q)
        clear = pair_clearance(pos, elbow, tip, graph.pairs)
        hit = graph.pairs[clear < GEN_CLEARANCE_MM]
        on_fiducial = np.zeros(0, dtype=np.int64)
        if len(graph.fiducial_pairs):
            fc = fiducial_clearance(pos, elbow, tip, fiducials.xy, fiducials.radius,
                                    graph.fiducial_pairs)
            on_fiducial = graph.fiducial_pairs[fc < GEN_CLEARANCE_MM, 0]
        if not len(hit) and not len(on_fiducial):
            return q
        # Redraw one side of each colliding pair (the movable one, else the first).
        pick = np.concatenate([np.where(movable[hit[:, 1]], hit[:, 1], hit[:, 0]), on_fiducial])
        pick = np.unique(pick[movable[pick]])
        if not pick.size:
            break
        q[pick] = redraw(pick)
    raise SettingsError("seed", None, f"no collision-free {what} poses found in "
                        f"{GEN_MAX_ROUNDS} rounds; lower --fill or change the seed")

