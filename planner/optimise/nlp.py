"""The catch-up of a group as one nonlinear program, in CasADi, solved by IPOPT.

The same problem as :func:`planner.optimise.catchup_qp.solve_catch_up` (the free rows'
knots on the grid, every other row fixed at its table motion), but with the
clearances as exact smooth constraints instead of linearisations: for each pair and
sample (knot or midpoint, where the linear motion between knots is checked), a
separating line ``n . x = c`` with ``|n| <= 1`` keeps both ends of one beta arm at least
its buffer plus half the asked margin on one side and the other arm's ends on the
other side. Two segments are that far apart exactly when such a line exists (they are
convex), so the constraint is neither conservative nor optimistic, and CasADi's
automatic derivatives give IPOPT its exact Jacobian and Hessian. The motor limits are
the linear step and second-difference bounds of the grid (the first step as from
rest), the rests on the goals are bounds, and the objective is smoothness (second
differences) plus a small pull towards the warm start.

Only the pair samples that come near (within :attr:`NlpSettings.active_mm` in the
warm start) carry a separating line; after a solve, every pair sample is checked and
the ones that fell short are added, up to :attr:`NlpSettings.rounds` solves.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.errors import DependencyError
from ..model.geometry import forward_kinematics
from ..model.neighbours import NeighbourGraph
from ..model.scenario import Positioners
from .catchup_qp import CatchUpProblem, CatchUpSettings, CatchUpSolve, asked_mm, blocking_rows
from .clearance import clearances
from .settings import RefineSettings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NlpSettings:
    """active_mm: pair samples whose warm-start clearance is below this get a
    separating line from the first solve; rounds: solves, each adding the samples the
    last one left short; max_iter, tol: IPOPT's iteration cap and tolerance; smooth,
    proximal: weights of the squared second differences and of the distance to the
    warm start (deg^2) in the objective; limit_margin: fraction of the motor limits
    the knots use (IPOPT keeps its constraints to about ``tol``, far inside the
    verifier's tolerance, so this can be near 1)."""

    active_mm: float = 2.0
    rounds: int = 6
    max_iter: int = 150
    tol: float = 1e-6
    smooth: float = 1.0
    proximal: float = 1e-3
    limit_margin: float = 0.998


def _casadi() -> Any:
    try:
        import casadi
    except ImportError as exc:   # pragma: no cover - casadi is a core dependency
        raise DependencyError("casadi", "test") from exc
    return casadi


def solve_catch_up_nlp(pos: Positioners, graph: NeighbourGraph, problem: CatchUpProblem,
                       settings: CatchUpSettings, nlp: NlpSettings | None = None
                       ) -> CatchUpSolve:
    """The problem's free rows re-timed by IPOPT (see the module docstring); ``qps``
    of the result counts IPOPT solves. ``ok`` as for the QPs: every clearance holds
    half its need at knots and midpoints."""
    st = nlp or NlpSettings()
    need = asked_mm(pos, problem, settings.margin_mm)
    q = problem.q.copy()
    samples = clearances(pos, q, problem.pairs)             # (2K - 1, P)
    active = samples < st.active_mm
    solves, worst = 0, float(samples.min(initial=np.inf))
    best, failed = q, False
    for _ in range(st.rounds):
        q_new = _solve(pos, problem, settings, st, q, active, need)
        solves += 1
        if q_new is None:
            failed = True
            break
        best = q_new
        samples = clearances(pos, q_new, problem.pairs)
        worst = float(samples.min(initial=np.inf))
        short = samples < 0.5 * need[None, :]
        if not short.any():
            return CatchUpSolve(q_new, True, solves, worst, problem.free[:0])
        if not (short & ~active).any():
            break
        active |= short
        q = q_new
    rs = RefineSettings(margin_mm=settings.margin_mm)
    return CatchUpSolve(best, False, solves, worst,
                        blocking_rows(pos, best, problem.pairs, need, problem.free, rs),
                        qp_failed=failed)


def _solve(pos: Positioners, problem: CatchUpProblem, settings: CatchUpSettings,
           st: NlpSettings, q0: np.ndarray, active: np.ndarray, need: np.ndarray
           ) -> np.ndarray | None:
    """One IPOPT solve from the knots q0 (K, N, 2) deg with separating lines on the
    ``active`` (2K - 1, P) pair samples; the new knots, or None where IPOPT fails."""
    ca = _casadi()
    free = problem.free
    k_count, f_count = len(problem.times), len(free)
    h = float(problem.times[1] - problem.times[0])
    margin = st.limit_margin
    opti = ca.Opti()
    x = opti.variable(k_count - 2, 2 * f_count)              # interior knots, deg
    first = ca.DM(q0[0, free].reshape(1, -1))
    last = ca.DM(q0[-1, free].reshape(1, -1))
    qf = ca.vertcat(first, x, last)                          # (K, 2F)
    vlim = np.repeat((pos.vmax[free] * margin * h).reshape(1, -1), k_count - 1, axis=0)
    alim = (pos.amax[free] * margin * h * h).reshape(1, -1)
    step = qf[1:, :] - qf[:-1, :]
    opti.subject_to(opti.bounded(-vlim, step, vlim))
    second = ca.vertcat(qf[1:2, :] - qf[0:1, :], qf[2:, :] - 2 * qf[1:-1, :] + qf[:-2, :])
    opti.subject_to(opti.bounded(-np.repeat(alim, k_count - 1, axis=0), second,
                                 np.repeat(alim, k_count - 1, axis=0)))
    lo, hi = _bounds(pos, problem, q0)
    opti.subject_to(opti.bounded(lo, x, hi))
    _separations(ca, opti, pos, problem, qf, q0, active, need)
    warm = q0[1:-1, free].reshape(k_count - 2, -1)
    d2 = qf[2:, :] - 2 * qf[1:-1, :] + qf[:-2, :]
    opti.minimize(st.smooth * ca.sumsqr(d2) + st.proximal * ca.sumsqr(x - warm))
    opti.set_initial(x, warm)
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "max_iter": st.max_iter, "tol": st.tol,
                 "acceptable_tol": 1e-4, "sb": "yes"})
    try:
        sol = opti.solve()
    except RuntimeError:
        log.debug("IPOPT: %s", opti.stats().get("return_status"))
        return None
    out = q0.copy()
    out[1:-1, free] = np.asarray(sol.value(x)).reshape(k_count - 2, f_count, 2)
    rng = pos.joint_range[free]
    out[:, free] = np.clip(out[:, free], rng[None, :, :, 0], rng[None, :, :, 1])
    return out


def _bounds(pos: Positioners, problem: CatchUpProblem, q0: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """(K - 2, 2F) deg each: the joint ranges, pinned to the goal from each row's
    ``until`` knot on (the rest)."""
    free, k_count = problem.free, len(problem.times)
    rng = pos.joint_range[free]                              # (F, 2, 2)
    lo = np.repeat(rng[:, :, 0].reshape(1, -1), k_count - 2, axis=0)
    hi = np.repeat(rng[:, :, 1].reshape(1, -1), k_count - 2, axis=0)
    for a, r in enumerate(free):
        k0 = max(1, int(problem.until[a])) - 1                # interior index of until
        lo[k0:, 2 * a:2 * a + 2] = q0[-1, r]
        hi[k0:, 2 * a:2 * a + 2] = q0[-1, r]
    return lo, hi


def _separations(ca: Any, opti: Any, pos: Positioners, problem: CatchUpProblem, qf: Any,
                 q0: np.ndarray, active: np.ndarray, need: np.ndarray) -> None:
    """A separating line for each active pair sample (see the module docstring), as a
    handful of vector constraints over all of them."""
    free = problem.free
    hs, ps = np.nonzero(active)
    if not len(hs):
        return
    k_count = len(problem.times)
    n_h = 2 * k_count - 1
    # Samples of the free rows' poses: knot k (h = 2k) or the midpoint after it.
    avg = np.zeros((n_h, k_count))
    avg[np.arange(0, n_h, 2), np.arange(k_count)] = 1.0
    avg[np.arange(1, n_h, 2), np.arange(k_count - 1)] = 0.5
    avg[np.arange(1, n_h, 2), np.arange(1, k_count)] = 0.5
    poses = ca.mtimes(ca.DM(avg), qf)                               # (2K - 1, 2F)

    def row(values: np.ndarray) -> Any:
        return ca.repmat(ca.DM(values.reshape(1, -1)), n_h, 1)
    alpha = (poses[:, 0::2] + row(pos.alpha_offset[free])) * (np.pi / 180)
    ab = alpha + poses[:, 1::2] * (np.pi / 180)
    ex = row(pos.base[free, 0]) + row(pos.l_alpha[free]) * ca.cos(alpha)
    ey = row(pos.base[free, 1]) + row(pos.l_alpha[free]) * ca.sin(alpha)
    sym = {"ex": ex, "ey": ey, "tx": ex + row(pos.l_beta[free]) * ca.cos(ab),
           "ty": ey + row(pos.l_beta[free]) * ca.sin(ab)}
    col = np.full(pos.n, -1)
    col[free] = np.arange(len(free))
    n_var = opti.variable(len(hs), 2)
    c_var = opti.variable(len(hs), 1)
    gap = 0.5 * need[ps]
    for rows, sign in ((problem.pairs[ps, 0], 1.0), (problem.pairs[ps, 1], -1.0)):
        for x, y in _ends(ca, pos, sym, col, rows, hs, q0, n_h):
            value = sign * (n_var[:, 0] * x + n_var[:, 1] * y - c_var)
            opti.subject_to(value >= ca.DM(pos.buffer[rows] + gap))
    opti.subject_to(n_var[:, 0] ** 2 + n_var[:, 1] ** 2 <= 1)
    guess = [_line_guess(pos, q0, int(hh), int(problem.pairs[p, 0]), int(problem.pairs[p, 1]))
             for hh, p in zip(hs, ps, strict=True)]
    opti.set_initial(n_var, np.array([g[0] for g in guess]))
    opti.set_initial(c_var, np.array([g[1] for g in guess]))


def _ends(ca: Any, pos: Positioners, sym: dict[str, Any], col: np.ndarray, rows: np.ndarray,
          hs: np.ndarray, q0: np.ndarray, n_h: int) -> list[tuple[Any, Any]]:
    """The (x, y) column vectors (M,) of the elbows and of the tips of ``rows`` at
    samples ``hs``: symbolic where a row is free, numbers where it is fixed."""
    free = col[rows] >= 0
    index = (np.maximum(col[rows], 0) * n_h + hs).tolist()     # column-major entries
    k, mid = hs // 2, hs % 2
    after = np.minimum(k + 1, len(q0) - 1)
    pose = np.where(mid[:, None] == 1, 0.5 * (q0[k, rows] + q0[after, rows]), q0[k, rows])
    e, t = forward_kinematics(pos.subset(rows), pose)
    keep = ca.DM(free.astype(float))
    out = []
    for (nx, ny), num in ((("ex", "ey"), e), (("tx", "ty"), t)):
        x = keep * sym[nx][index] + ca.DM(np.where(free, 0.0, num[:, 0]))
        y = keep * sym[ny][index] + ca.DM(np.where(free, 0.0, num[:, 1]))
        out.append((x, y))
    return out


def _line_guess(pos: Positioners, q0: np.ndarray, hh: int, i: int, j: int
                ) -> tuple[np.ndarray, float]:
    """A separating line's start: the unit normal from j's arm towards i's (between
    their midpoints) and the offset halfway."""
    k, mid = divmod(hh, 2)
    pose = q0[k] if not mid else 0.5 * (q0[k] + q0[k + 1])
    rows = np.array([i, j])
    e, t = forward_kinematics(pos.subset(rows), pose[rows])
    ci, cj = 0.5 * (e[0] + t[0]), 0.5 * (e[1] + t[1])
    d = ci - cj
    n = d / max(float(np.linalg.norm(d)), 1e-9)
    return n, float(n @ (0.5 * (ci + cj)))
