"""Artificial potential fields: the reference APF and the paper's CAPF.

Positions are fiber tips (mm); the field acts on joints (deg) through the arm
Jacobians. For positioner i with tip ``p_i`` and goal ``g_i``:

    psi_i = lambda1 |p_i - g_i|^2 / L_i^2 + lambda2 sum_j rep(r_ij)      (APF)
    xi_i  = psi_i + lambda3 sum_{j adjacent} |p_j - g_j|^2 / L_j^2       (CAPF)

    rep(r) = max(0, (D^2 - r^2) / (r^2 - d^2))        for r > d

With ``capture_fraction`` set, the attractive terms are Huber (quadratic
within rho of the goal, conic beyond): see :class:`FieldSettings`.

Lengths in the attractive terms are measured in units of ``L_i = l_beta`` of
each positioner. The paper balances a squared length against a dimensionless
repulsion without stating its length unit, so lambda2 / lambda1 = 0.05 means
nothing until one is chosen; in millimetres the attraction of a 20 mm error
(400 mm^2) swamps the repulsion until 0.05 mm from contact. In units of the arm
length the balance is the same for every instrument, from DESI to 6 mm pitch.

``r_ij`` is the distance between fiber tips (``repulsion="tip"``, the paper's) or
between beta-arm segments (``"capsule"``, the default). The paper prints the
repulsive term as ``min(0, (r^2 - D^2)/(r^2 - d^2))``, which is <= 0 and falls to
-inf as r -> d: descending it pulls positioners *together*. We use its negation,
which rises to +inf at r = d and vanishes at r >= D (the repulsion the paper means).

Attraction. ``attraction="tip"`` is the paper's ``lambda1 |p_i - g_i|^2``.
The default ``"joint"`` is ``lambda1 (theta_i - theta_g)^T G_i (theta_i - theta_g)``
with ``G_i = J^T J + mu I`` at the goal pose: equal to the paper's term to second
order at the goal (so the same equilibria to first order, and the same
completeness equation), but a tip-space potential cannot see joint limits (a
folded start at alpha = 0 pinned against its hard stop while the goal lies at
alpha = 275 deg), while the straight joint path stays inside the joint box.

The control law follows the paper's Eq. for grad xi: joint velocities

    u_i = -gain_i * [ d psi_i / d theta_i  +  2 lambda3 J_i^T sum_{j adjacent} (p_j - g_j) ]

The cooperative part is *not* the gradient of xi_i with respect to i's joints
(xi_i's cooperative term does not depend on them): it injects the neighbours'
tip errors into i's motion, which is what the paper's completeness matrix
Lambda encodes (off-diagonal 2 lambda3 blocks). ``gain_i`` makes the attractive
time constant near the goal equal to ``time_constant_s`` (see
:func:`joint_gain`); velocities are then saturated per joint, keeping direction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.errors import SettingsError
from ..model.geometry import (
    DEG,
    capsule_distance_gradient,
    forward_kinematics,
    pair_distance_bounded,
    tip_jacobian,
)
from ..model.neighbours import NeighbourGraph, adjacent_pairs
from ..model.scenario import FieldParameters, Positioners

FIELDS = ("apf", "capf")
REPULSIONS = ("capsule", "tip")
ATTRACTIONS = ("joint", "tip")
#: Damping mu of the goal metric G = J^T J + mu I, as a fraction of (l_beta pi/180)^2.
DAMPING_FRACTION = 0.01
#: Default width D - d of the repulsive zone, as a fraction of l_beta (mm/mm).
ACTIVATION_FRACTION = 0.05
#: Floor (mm^2) on r^2 - d^2 so the repulsion stays finite at contact.
_REP_FLOOR_MM2 = 1e-6


@dataclass(frozen=True)
class FieldSettings:
    """Which field and its parameters. ``D``/``d`` in mm; ``None`` = derived per
    pair: ``d`` = sum of the two collision buffers (contact), ``D`` = ``d`` +
    :data:`ACTIVATION_FRACTION` x mean l_beta of the pair.

    ``capture_fraction``: the attraction is quadratic within a capture radius
    rho = capture_fraction x l_beta of the goal and conic beyond (its force is
    capped), so that far from its goal a positioner's attraction cannot
    overpower the repulsion near contact, while near its goal the repulsion of
    a close neighbour displaces it little. ``None``: the paper's pure quadratic."""

    field: str = "capf"
    repulsion: str = "capsule"
    attraction: str = "joint"
    capture_fraction: float | None = 0.06
    lambda1: float = 1.0
    lambda2: float = 0.05
    lambda3: float = 0.03
    D: float | None = None
    d: float | None = None

    def __post_init__(self) -> None:
        if self.field not in FIELDS:
            raise SettingsError("field", self.field, f"choose one of {', '.join(FIELDS)}")
        if self.repulsion not in REPULSIONS:
            raise SettingsError("repulsion", self.repulsion,
                                f"choose one of {', '.join(REPULSIONS)}")
        if self.capture_fraction is not None and not self.capture_fraction > 0:
            raise SettingsError("capture_fraction", self.capture_fraction, "must be > 0 or None")
        if self.attraction not in ATTRACTIONS:
            raise SettingsError("attraction", self.attraction,
                                f"choose one of {', '.join(ATTRACTIONS)}")
        if not self.lambda1 > 0:
            raise SettingsError("lambda1", self.lambda1, "must be > 0")
        for name in ("lambda2", "lambda3"):
            if not getattr(self, name) >= 0:
                raise SettingsError(name, getattr(self, name), "must be >= 0")
        for name in ("D", "d"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise SettingsError(name, v, "must be > 0 mm")
        if self.D is not None and self.d is not None and self.D <= self.d:
            raise SettingsError("D", self.D, f"must exceed d={self.d} mm")

    @classmethod
    def from_parameters(cls, p: FieldParameters, **overrides: object) -> FieldSettings:
        """Settings from a scenario's ``parameters``, with flag overrides (None = keep)."""
        values: dict[str, object] = {"lambda1": p.lambda1, "lambda2": p.lambda2,
                                     "lambda3": p.lambda3, "D": p.D, "d": p.d}
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)  # type: ignore[arg-type]

    @property
    def cooperative(self) -> float:
        """lambda3 as used: 0 for the APF."""
        return self.lambda3 if self.field == "capf" else 0.0


@dataclass(frozen=True)
class Field:
    """A field built for one scenario. goal_q (N, 2) deg goal poses, goal (N, 2)
    mm their tips; metric (N, 2, 2) mm^2/deg^2, G = J^T J + mu I at the goal pose;
    pairs (P, 2) repulsive pairs with per-pair radii d, D (P,) mm; coop_pairs
    (A, 2) adjacent pairs for the cooperative term."""

    settings: FieldSettings
    pos: Positioners
    goal_q: np.ndarray
    goal: np.ndarray
    metric: np.ndarray
    scale: np.ndarray
    capture: np.ndarray
    pairs: np.ndarray
    d: np.ndarray
    D: np.ndarray
    coop_pairs: np.ndarray


def length_scale(pos: Positioners) -> np.ndarray:
    """(N,) mm: the length unit L of the attractive terms (l_beta)."""
    return pos.l_beta.copy()


def goal_metric(pos: Positioners, q: np.ndarray) -> np.ndarray:
    """G = (J^T J + mu I) / L^2, (N, 2, 2) 1/deg^2, at poses q (N, 2) deg."""
    jt = tip_jacobian(pos, q)
    m = np.einsum("nki,nkj->nij", jt, jt)
    mu = DAMPING_FRACTION * (pos.l_beta * DEG) ** 2
    m[:, 0, 0] += mu
    m[:, 1, 1] += mu
    return m / length_scale(pos)[:, None, None] ** 2


def build_field(pos: Positioners, graph: NeighbourGraph, goal_q: np.ndarray,
                settings: FieldSettings) -> Field:
    """Resolve goals, per-pair radii and the cooperative neighbourhoods."""
    goal_q = np.asarray(goal_q, float)
    _, goal = forward_kinematics(pos, goal_q)
    i, j = graph.pairs[:, 0], graph.pairs[:, 1]
    d = pos.buffer[i] + pos.buffer[j] if settings.d is None else np.full(len(i), settings.d)
    if settings.D is None:
        D = d + ACTIVATION_FRACTION * 0.5 * (pos.l_beta[i] + pos.l_beta[j])
    else:
        D = np.full(len(i), settings.D)
    if np.any(D <= d):
        raise SettingsError("D", settings.D, "activation radius must exceed the safety "
                            "radius d of every pair")
    return Field(settings=settings, pos=pos, goal_q=goal_q, goal=goal,
                 metric=goal_metric(pos, goal_q), scale=length_scale(pos),
                 capture=np.full(pos.n, np.inf if settings.capture_fraction is None
                                 else settings.capture_fraction),
                 pairs=graph.pairs, d=d, D=D,
                 coop_pairs=adjacent_pairs(pos, graph))


def repulsion(r: np.ndarray, d: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rep(r) and d rep / d r (1/mm) for distances r (mm)."""
    den = np.maximum(r**2 - d**2, _REP_FLOOR_MM2)
    active = r < D
    value = np.where(active, (D**2 - r**2) / den, 0.0)
    slope = np.where(active, -2.0 * r * (D**2 - d**2) / den**2, 0.0)
    return value, slope


@dataclass(frozen=True)
class PairGeometry:
    """Per-pair distance r (P,) mm and its joint derivatives dr_i, dr_j (P, 2) mm/deg."""

    r: np.ndarray
    dr_i: np.ndarray
    dr_j: np.ndarray


def pair_geometry(field: Field, q: np.ndarray) -> PairGeometry:
    """Distances between the pairs' tips or beta arms at joints q (N, 2) deg.

    Derivatives are computed only where r may be below D (elsewhere the
    repulsion vanishes and they are left 0); r there is a lower bound >= D."""
    pos, pairs = field.pos, field.pairs
    elbow, tip = forward_kinematics(pos, q)
    jt = tip_jacobian(pos, q)
    dr_i, dr_j = np.zeros((len(pairs), 2)), np.zeros((len(pairs), 2))
    if field.settings.repulsion == "tip":
        i, j = pairs.T
        gap = tip[i] - tip[j]
        r = np.hypot(gap[:, 0], gap[:, 1])
        act = np.flatnonzero(r < field.D)
        n = _unit(gap[act], r[act], pos.base[i[act]] - pos.base[j[act]])
        dr_i[act] = np.einsum("pk,pkj->pj", n, jt[i[act]])
        dr_j[act] = -np.einsum("pk,pkj->pj", n, jt[j[act]])
        return PairGeometry(r, dr_i, dr_j)
    r, exact = pair_distance_bounded(elbow, tip, pairs, field.D)
    act = np.flatnonzero(exact)
    i, j = pairs[act, 0], pairs[act, 1]
    _, dr_i[act], dr_j[act] = capsule_distance_gradient(pos, q[i], q[j], i, j)
    return PairGeometry(r, dr_i, dr_j)


def _unit(gap: np.ndarray, r: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    ok = r > 1e-12
    fb = fallback / np.maximum(np.linalg.norm(fallback, axis=1, keepdims=True), 1e-12)
    return np.where(ok[:, None], gap / np.where(ok, r, 1.0)[:, None], fb)


def potential(field: Field, q: np.ndarray, i: int) -> float:
    """psi_i (APF) or xi_i (CAPF) at joints q (N, 2) deg, in mm^2."""
    st, pos = field.settings, field.pos
    _, tip = forward_kinematics(pos, q)
    if st.attraction == "tip":
        e = float(np.linalg.norm(tip[i] - field.goal[i])) / field.scale[i]
    else:
        dq = q[i] - field.goal_q[i]
        e = float(np.sqrt(dq @ field.metric[i] @ dq))
    value = st.lambda1 * float(_huber(np.array(e), field.capture[i]))
    geo = pair_geometry(field, q)
    mine = (field.pairs[:, 0] == i) | (field.pairs[:, 1] == i)
    rep, _ = repulsion(geo.r[mine], field.d[mine], field.D[mine])
    value += st.lambda2 * float(rep.sum())
    if st.cooperative:
        cp = field.coop_pairs
        others = np.concatenate([cp[cp[:, 0] == i, 1], cp[cp[:, 1] == i, 0]])
        e_j = np.linalg.norm(tip[others] - field.goal[others], axis=1) / field.scale[others]
        value += st.cooperative * float(np.sum(_huber(e_j, field.capture[others])))
    return value


@dataclass(frozen=True)
class FieldEval:
    """The field at one configuration, per positioner (N, 2) in 1/deg:
    attract and repel (together d psi_i / d theta_i) and coop (the cooperative
    injection); r (P,) pair distances (mm); error (N,) tip distance to goal (mm)."""

    attract: np.ndarray
    repel: np.ndarray
    coop: np.ndarray
    r: np.ndarray
    error: np.ndarray

    @property
    def own(self) -> np.ndarray:
        """d psi_i / d theta_i (N, 2) mm^2/deg."""
        return self.attract + self.repel

    @property
    def total(self) -> np.ndarray:
        """The paper's grad xi (grad psi for the APF) in joint space."""
        return self.attract + self.repel + self.coop


def evaluate(field: Field, q: np.ndarray) -> FieldEval:
    """Evaluate the field at joints q (N, 2) deg (vectorised over positioners and pairs)."""
    st, pos, n = field.settings, field.pos, field.pos.n
    _, tip = forward_kinematics(pos, q)
    jt = tip_jacobian(pos, q)
    err = tip - field.goal
    scaled = err / field.scale[:, None] ** 2  # (p - g) / L^2, 1/mm
    if st.attraction == "tip":
        attract = 2.0 * st.lambda1 * np.einsum("nk,nkj->nj", scaled, jt)
        e = np.hypot(err[:, 0], err[:, 1]) / field.scale
    else:
        gdq = np.einsum("nij,nj->ni", field.metric, q - field.goal_q)
        attract = 2.0 * st.lambda1 * gdq
        e = np.sqrt(np.maximum(np.einsum("ni,ni->n", q - field.goal_q, gdq), 0.0))
    factor = _huber_factor(e, field.capture)
    attract *= factor[:, None]
    geo = pair_geometry(field, q)
    _, slope = repulsion(geo.r, field.d, field.D)
    w = st.lambda2 * slope[:, None]
    i, j = field.pairs[:, 0], field.pairs[:, 1]
    repel = _scatter(n, i, w * geo.dr_i) + _scatter(n, j, w * geo.dr_j)
    coop = np.zeros((n, 2))
    if st.cooperative and len(field.coop_pairs):
        a, b = field.coop_pairs[:, 0], field.coop_pairs[:, 1]
        capped = scaled * _huber_factor(np.hypot(err[:, 0], err[:, 1]) / field.scale,
                                        field.capture)[:, None]
        summed = _scatter(n, a, capped[b]) + _scatter(n, b, capped[a])  # neighbours' errors
        coop = 2.0 * st.cooperative * np.einsum("nk,nkj->nj", summed, jt)
    return FieldEval(attract=attract, repel=repel, coop=coop, r=geo.r,
                     error=np.hypot(err[:, 0], err[:, 1]))


def _huber(e: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """e^2 within rho, 2 rho e - rho^2 beyond (rho = inf: e^2)."""
    rho_safe = np.where(np.isfinite(rho), rho, 0.0)  # the quadratic branch is taken there
    return np.where(e <= rho, e**2, 2.0 * rho_safe * e - rho_safe**2)


def _huber_factor(e: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """d huber / d(e^2) ratio to the quadratic's: 1 within rho, rho / e beyond."""
    return np.where(e <= rho, 1.0, rho / np.maximum(e, 1e-300))


def _scatter(n: int, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Sum rows of values (P, 2) into (n, 2) by index (np.bincount is the fast add.at)."""
    return np.stack([np.bincount(index, values[:, k], minlength=n) for k in range(2)], axis=1)


def joint_gain(pos: Positioners, settings: FieldSettings,
               time_constant_s: float | np.ndarray) -> np.ndarray:
    """(N,) deg^2/s: gain of the plain gradient law making the attractive term
    alone decay with time constant ``time_constant_s`` near the goal, taking
    |J|^2 / L^2 ~ (pi/180)^2 (J ~ l_beta mm/rad, L = l_beta)."""
    return length_scale(pos) ** 2 / (2.0 * settings.lambda1 * time_constant_s
                                     * (pos.l_beta * DEG) ** 2)


def saturate(u: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Scale each positioner's joint velocity (N, 2) deg/s so no joint exceeds vmax,
    keeping its direction."""
    scale = np.min(np.where(np.abs(u) > vmax, vmax / np.maximum(np.abs(u), 1e-300), 1.0),
                   axis=1)
    return u * scale[:, None]
