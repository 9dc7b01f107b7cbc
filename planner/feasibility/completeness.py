"""The completeness equation (paper Sec. 5.1) as a sparse pre-check.

At an equilibrium every positioner's field vanishes, F(x) = 0. Linearised
around the targets x = g + delta it reads

    (Lambda + Gamma) delta = -F(g),        i.e. (Lambda + Gamma) x + Theta = 0

with Theta = F(g) - (Lambda + Gamma) g. Lambda holds the attractive and
cooperative terms, Gamma the linearised repulsion. F(g) is the repulsion the
targets exert on each other (attraction and cooperation vanish there), so the
field's equilibrium is the target configuration exactly when no two targets sit
inside each other's repulsive zone; otherwise ``delta`` predicts how far off it
settles. The derivation, with the paper's sign slips, is in
``analysis/completeness_derivation.md``.

Two variants, as in :mod:`planner.fields`:

- ``tip`` repulsion: unknowns are tip positions (2 per positioner, mm), the
  paper's formulation; Q(a, b) = (a - b) / (|a - b|^2 - d^2)^2 is expanded to
  first order at the targets.
- ``capsule`` repulsion: unknowns are joint angles (2 per positioner, deg); the
  capsule distance is linearised, r = r0 + a_i . dtheta_i + a_j . dtheta_j, and
  tip displacements are J delta.

Everything is assembled as one :mod:`scipy.sparse` matrix over the focal plane
(2x2 blocks only between adjacent pairs and pairs whose targets repel) and
solved with a sparse LU factorisation. Each neighbourhood (a positioner and its
adjacent ones, the paper's N^i) is also solved locally (the others held at
their targets), and its local matrix's conditioning and stability checked.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model.geometry import tip_jacobian
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Scenario
from ..potential.apf import (
    Field,
    FieldSettings,
    build_field,
    goal_metric,
    length_scale,
    pair_geometry,
    repulsion,
)
from .check import CheckResult, check

#: A neighbourhood whose equilibrium is predicted this far (mm, tip) or more from
#: its targets is predicted incomplete (the rollouts' convergence tolerance).
DEFAULT_TOLERANCE_MM = 0.1
#: Condition number above which a neighbourhood's local matrix counts as singular.
ILL_CONDITIONED = 1e10


@dataclass(frozen=True)
class CompletenessSystem:
    """The assembled equation. matrix (2N, 2N) csr = Lambda + Gamma; lam, gamma
    the two parts; rhs (2N,) = -F(g); unknowns 'tip' (mm) or 'joint' (deg);
    jacobian (N, 2, 2) mm/deg at the targets (maps joint to tip displacements);
    goal (N, 2) mm target tips; active (K, 2) repelling pairs at the targets."""

    unknowns: str
    lam: sp.csr_matrix
    gamma: sp.csr_matrix
    rhs: np.ndarray
    goal: np.ndarray
    jacobian: np.ndarray
    active: np.ndarray
    coop_pairs: np.ndarray

    @property
    def matrix(self) -> sp.csr_matrix:
        return (self.lam + self.gamma).tocsr()

    @property
    def theta(self) -> np.ndarray:
        """Theta of (Lambda + Gamma) x + Theta = 0 in the tip formulation (x = tips)."""
        return -self.rhs - self.matrix @ self.goal.ravel()


def _blocks(n: int, bi: np.ndarray, bj: np.ndarray, blocks: np.ndarray) -> sp.csr_matrix:
    """A (2n, 2n) sparse matrix from 2x2 blocks (K, 2, 2) at block rows bi, cols bj
    (duplicates summed)."""
    r = (2 * bi[:, None, None] + np.arange(2)[None, :, None]).repeat(2, axis=2)
    c = (2 * bj[:, None, None] + np.arange(2)[None, None, :]).repeat(2, axis=1)
    return sp.coo_matrix((blocks.ravel(), (r.ravel(), c.ravel())), shape=(2 * n, 2 * n)).tocsr()


def build_system(fld: Field) -> CompletenessSystem:
    """Assemble the completeness equation of ``fld`` around its goals."""
    if fld.settings.repulsion == "tip":
        return _build_tip(fld)
    return _build_joint(fld)


def _lambda_blocks(fld: Field, diag: np.ndarray,
                   coop: tuple[np.ndarray, np.ndarray]) -> sp.csr_matrix:
    n = fld.pos.n
    a, b = fld.coop_pairs[:, 0], fld.coop_pairs[:, 1]
    lam3 = fld.settings.cooperative
    bi = np.concatenate([np.arange(n), a, b])
    bj = np.concatenate([np.arange(n), b, a])
    blocks = np.concatenate([diag, lam3 * coop[0], lam3 * coop[1]])
    return _blocks(n, bi, bj, blocks)


def _build_tip(fld: Field) -> CompletenessSystem:
    st, pos, g = fld.settings, fld.pos, fld.goal
    n, eye = pos.n, np.eye(2)
    L2 = fld.scale**2
    diag = 2.0 * st.lambda1 * eye[None] / L2[:, None, None]
    a, b = fld.coop_pairs[:, 0], fld.coop_pairs[:, 1]
    coop = (2.0 * eye[None] / L2[b, None, None], 2.0 * eye[None] / L2[a, None, None])
    lam = _lambda_blocks(fld, diag, coop)
    i, j = fld.pairs[:, 0], fld.pairs[:, 1]
    v = g[i] - g[j]
    r = np.hypot(v[:, 0], v[:, 1])
    act = np.flatnonzero((r < fld.D) & (r > fld.d))
    i, j, v, d, D = i[act], j[act], v[act], fld.d[act], fld.D[act]
    s = np.einsum("ki,ki->k", v, v) - d**2
    omega = D**2 - d**2
    q0 = v / s[:, None] ** 2                                           # Q(g_i, g_j)
    m = eye[None] / s[:, None, None] ** 2 - 4.0 * np.einsum("ki,kj->kij", v, v) \
        / s[:, None, None] ** 3                                        # dQ/da at targets
    w = (-2.0 * st.lambda2 * omega)[:, None, None]  # force on i: w Q(p_i, p_j)
    gamma = _blocks(n, np.concatenate([i, i, j, j]), np.concatenate([i, j, j, i]),
                    np.concatenate([w * m, -w * m, w * m, -w * m]))
    force = np.zeros((n, 2))
    np.add.at(force, i, w[:, 0] * q0)
    np.add.at(force, j, -w[:, 0] * q0)
    jac = tip_jacobian(pos, fld.goal_q)
    return CompletenessSystem("tip", lam, gamma, -force.ravel(), g, jac,
                              fld.pairs[act], fld.coop_pairs)


def _build_joint(fld: Field) -> CompletenessSystem:
    st, pos = fld.settings, fld.pos
    n = pos.n
    jac = tip_jacobian(pos, fld.goal_q)
    L2 = length_scale(pos) ** 2
    diag = 2.0 * st.lambda1 * goal_metric(pos, fld.goal_q)
    a, b = fld.coop_pairs[:, 0], fld.coop_pairs[:, 1]
    jtj_ab = np.einsum("kxi,kxj->kij", jac[a], jac[b])
    coop = (2.0 * jtj_ab / L2[b, None, None],
            2.0 * np.transpose(jtj_ab, (0, 2, 1)) / L2[a, None, None])
    lam = _lambda_blocks(fld, diag, coop)
    geo = pair_geometry(fld, fld.goal_q)
    act = np.flatnonzero((geo.r < fld.D) & (geo.r > fld.d))
    i, j = fld.pairs[act, 0], fld.pairs[act, 1]
    r, d, D = geo.r[act], fld.d[act], fld.D[act]
    ai, aj = geo.dr_i[act], geo.dr_j[act]
    _, slope = repulsion(r, d, D)
    den = r**2 - d**2
    omega = D**2 - d**2
    curv = -2.0 * omega / den**2 + 8.0 * r**2 * omega / den**3     # d slope / d r
    w = (st.lambda2 * curv)[:, None, None]
    outer = lambda x, y: np.einsum("ki,kj->kij", x, y)  # noqa: E731
    gamma = _blocks(n, np.concatenate([i, i, j, j]), np.concatenate([i, j, j, i]),
                    np.concatenate([w * outer(ai, ai), w * outer(ai, aj),
                                    w * outer(aj, aj), w * outer(aj, ai)]))
    force = np.zeros((n, 2))
    np.add.at(force, i, st.lambda2 * slope[:, None] * ai)
    np.add.at(force, j, st.lambda2 * slope[:, None] * aj)
    return CompletenessSystem("joint", lam, gamma, -force.ravel(), fld.goal, jac,
                              fld.pairs[act], fld.coop_pairs)


@dataclass(frozen=True)
class Neighbourhood:
    """One neighbourhood's prediction. ``centre``/``members`` are positioner ids;
    ``displacement_mm``: the largest predicted tip displacement of a member (global
    solve); ``local_displacement_mm``: the same from the neighbourhood's own system;
    ``condition``: its local matrix's condition number; ``stable``: the symmetric
    part of the local matrix is positive definite (the equilibrium is a minimum)."""

    centre: int
    members: tuple[int, ...]
    displacement_mm: float
    local_displacement_mm: float
    condition: float
    stable: bool

    def to_json(self) -> dict[str, object]:
        return {"centre": self.centre, "members": list(self.members),
                "displacement_mm": round(self.displacement_mm, 6),
                "local_displacement_mm": round(self.local_displacement_mm, 6),
                "condition": float(f"{self.condition:.4g}"), "stable": self.stable}


@dataclass(frozen=True)
class CompletenessResult:
    """Prediction for a whole field. displacement (N,) mm predicted tip offset of
    each positioner's equilibrium from its target (NaN if the global system is
    singular); neighbourhoods: one per positioner; incomplete: those predicted
    incomplete (displacement above tolerance, singular, or unstable)."""

    system: CompletenessSystem
    displacement: np.ndarray
    neighbourhoods: tuple[Neighbourhood, ...]
    tolerance_mm: float
    singular: bool
    wall_time_s: float

    @property
    def incomplete(self) -> tuple[Neighbourhood, ...]:
        return tuple(h for h in self.neighbourhoods if _is_incomplete(h, self.tolerance_mm))

    @property
    def complete(self) -> bool:
        return not self.singular and not self.incomplete

    def to_json(self, limit: int | None = None) -> dict[str, object]:
        bad = self.incomplete
        shown = bad if limit is None else bad[:limit]
        return {"complete_predicted": self.complete, "tolerance_mm": self.tolerance_mm,
                "unknowns": self.system.unknowns, "singular": self.singular,
                "repelling_target_pairs": int(len(self.system.active)),
                "incomplete_neighbourhoods": len(bad),
                "neighbourhoods": [h.to_json() for h in shown],
                "wall_time_s": round(self.wall_time_s, 6)}


def _is_incomplete(h: Neighbourhood, tol: float) -> bool:
    return (not np.isfinite(h.displacement_mm) or h.displacement_mm > tol
            or h.local_displacement_mm > tol or h.condition > ILL_CONDITIONED or not h.stable)


def solve_system(system: CompletenessSystem, ids: np.ndarray,
                 tolerance_mm: float = DEFAULT_TOLERANCE_MM, t0: float | None = None
                 ) -> CompletenessResult:
    """Solve globally (sparse LU) and per neighbourhood (dense, batched)."""
    t0 = time.perf_counter() if t0 is None else t0
    n = len(ids)
    matrix = system.matrix.tocsc()
    singular = False
    try:
        delta = spla.splu(matrix).solve(system.rhs)
        if not np.all(np.isfinite(delta)):
            raise RuntimeError("non-finite solution")
    except RuntimeError:  # exactly singular: a finding, reported per neighbourhood
        singular, delta = True, np.full(2 * n, np.nan)
    disp = _tip_displacement(system, delta.reshape(n, 2))
    members = _neighbourhoods(n, system.coop_pairs)
    local, cond, stable = _local_solves(system, matrix, members)
    hoods = tuple(
        Neighbourhood(centre=int(ids[c]), members=tuple(int(ids[k]) for k in m),
                      displacement_mm=float(np.max(disp[m])), local_displacement_mm=local[c],
                      condition=cond[c], stable=bool(stable[c]))
        for c, m in enumerate(members))
    return CompletenessResult(system, disp, hoods, tolerance_mm, singular,
                              time.perf_counter() - t0)


def _tip_displacement(system: CompletenessSystem, delta: np.ndarray) -> np.ndarray:
    if system.unknowns == "joint":
        delta = np.einsum("nxj,nj->nx", system.jacobian, delta)
    return np.hypot(delta[:, 0], delta[:, 1])


def _neighbourhoods(n: int, coop_pairs: np.ndarray) -> list[np.ndarray]:
    """Members (centre first) of each positioner's neighbourhood."""
    adj: list[list[int]] = [[c] for c in range(n)]
    for a, b in coop_pairs:
        adj[a].append(int(b))
        adj[b].append(int(a))
    return [np.array(m) for m in adj]


def _local_solves(system: CompletenessSystem, matrix: sp.csc_matrix,
                  members: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per neighbourhood: local displacement, condition number, stability (batched
    over neighbourhoods of the same size)."""
    n = len(members)
    local, cond, stable = np.zeros(n), np.zeros(n), np.zeros(n, bool)
    csr = matrix.tocsr()
    rhs = system.rhs.reshape(-1, 2)
    sizes = np.array([len(m) for m in members])
    for size in np.unique(sizes):
        which = np.flatnonzero(sizes == size)
        idx = np.stack([members[c] for c in which])                    # (B, size)
        dof = (2 * idx[:, :, None] + np.arange(2)).reshape(len(which), -1)
        sub = np.stack([csr[d][:, d].toarray() for d in dof])          # (B, 2s, 2s)
        b = rhs[idx].reshape(len(which), -1)
        s = np.linalg.svd(sub, compute_uv=False)
        cond[which] = s[:, 0] / np.maximum(s[:, -1], 1e-300)
        ok = cond[which] < ILL_CONDITIONED
        x = np.zeros(b.shape)
        if ok.any():
            x[ok] = np.linalg.solve(sub[ok], b[ok][:, :, None])[:, :, 0]
        d2 = x.reshape(len(which), size, 2)
        if system.unknowns == "joint":
            d2 = np.einsum("bnxj,bnj->bnx", system.jacobian[idx], d2)
        local[which] = np.where(ok, np.hypot(d2[..., 0], d2[..., 1]).max(axis=1), np.inf)
        sym = 0.5 * (sub + np.transpose(sub, (0, 2, 1)))
        stable[which] = np.linalg.eigvalsh(sym)[:, 0] > 0
    return local, cond, stable


def predict(scenario: Scenario, settings: FieldSettings | None = None,
            tolerance_mm: float = DEFAULT_TOLERANCE_MM, checked: CheckResult | None = None,
            graph: NeighbourGraph | None = None) -> CompletenessResult:
    """Build and solve the completeness equation of ``scenario`` (defaults: CAPF,
    capsule repulsion, the scenario's parameters) around its checked end poses."""
    t0 = time.perf_counter()
    settings = settings or FieldSettings.from_parameters(scenario.parameters)
    graph = graph or neighbour_graph(scenario.positioners, scenario.fiducials)
    checked = checked or check(scenario, graph)
    fld = build_field(scenario.positioners, graph, checked.end_pose, settings)
    return solve_system(build_system(fld), scenario.positioners.ids, tolerance_mm, t0)

