"""Late starts: is a command table collision-free when any positioner starts up to
``S`` seconds late, whatever the mix of delays?

A positioner started ``d`` late holds its start pose for ``d`` and then runs its knots
``d`` later (its end pose is held anyway). A pair's clearance depends only on the lag
``l = d_j - d_i`` in ``[-S, S]``, and changes with the lag no faster than ``w_j``, the
fastest any point of j's beta arm can move (``((l_alpha + l_beta) v_alpha + l_beta
v_beta) pi / 180`` mm/s at its speed limits). So with the lowest clearance over the
whole motion (the verifier's conservative continuous sweep) at two lags ``a < b``
both ``c_a, c_b >= 0``, every lag between them is clear if ``c_a + c_b >= w_j (b -
a)``; otherwise the interval is halved, pair by pair, until that holds or a lag with
a collision is found (a real counterexample: the delays that make them touch), or
:attr:`SkewSettings.max_depth` halvings leave it unproven (reported as a violation).
Nothing is sampled at random: every lag of ``[-S, S]`` is covered.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .io.export import CommandTable
from .model.errors import SettingsError
from .model.geometry import kernel_arms
from .model.kernels import sweep_pairs
from .model.neighbours import neighbour_graph
from .model.scenario import Scenario


@dataclass(frozen=True)
class SkewSettings:
    """initial_lags: lags sampled evenly over [-S, S] to begin with; max_depth:
    halvings of a lag interval before a pair is reported unproven; max_step_deg: the
    sweep's joint step between samples inside an interval (as the verifier's)."""

    initial_lags: int = 9
    max_depth: int = 14
    max_step_deg: float = 0.2

    def __post_init__(self) -> None:
        if self.initial_lags < 2 or self.max_depth < 0:
            raise SettingsError("initial_lags", self.initial_lags, "need >= 2 lags, depth >= 0")


@dataclass(frozen=True)
class SkewViolation:
    """Positioners ``positioner`` and ``other`` (ids) touch when ``other`` starts
    ``lag_s`` later than ``positioner`` (negative: earlier); clearance_mm at that lag
    (NaN where unproven: the bound could not be closed within ``max_depth``)."""

    positioner: int
    other: int
    lag_s: float
    clearance_mm: float

    def to_json(self) -> dict[str, object]:
        return {"positioner": self.positioner, "other": self.other,
                "lag_s": round(self.lag_s, 6),
                "clearance_mm": None if np.isnan(self.clearance_mm)
                else round(self.clearance_mm, 6)}


@dataclass(frozen=True)
class SkewResult:
    """skew_s checked; violations (one per pair, its first lag found); the lowest
    clearance (mm) seen at any lag evaluated; sweeps: pair sweeps run."""

    skew_s: float
    violations: tuple[SkewViolation, ...]
    min_clearance_mm: float
    sweeps: int
    wall_time_s: float

    @property
    def ok(self) -> bool:
        return not self.violations

    def to_json(self, limit: int = 20) -> dict[str, object]:
        return {"skew_s": self.skew_s, "ok": self.ok, "violations": len(self.violations),
                "first_violations": [v.to_json() for v in self.violations[:limit]],
                "min_clearance_mm": round(self.min_clearance_mm, 6), "sweeps": self.sweeps,
                "wall_time_s": round(self.wall_time_s, 6)}


def arm_speed(scenario: Scenario) -> np.ndarray:
    """(N,) mm/s: the fastest any point of each beta arm moves at its speed limits."""
    pos = scenario.positioners
    return np.radians((pos.l_alpha + pos.l_beta) * pos.vmax[:, 0] + pos.l_beta * pos.vmax[:, 1])


def verify_skew(scenario: Scenario, table: CommandTable, skew_s: float,
                settings: SkewSettings | None = None) -> SkewResult:
    """Check every neighbour pair of ``table`` at every lag in [-skew_s, skew_s] (see
    the module docstring). The table must hold the scenario's positioners (check it
    with :func:`planner.verification.verify` first: that covers limits and lag 0)."""
    t0 = time.perf_counter()
    st = settings or SkewSettings()
    if not skew_s > 0:
        raise SettingsError("skew_s", skew_s, "must be > 0")
    pairs = neighbour_graph(scenario.positioners, scenario.fiducials).pairs
    sweep = LagSweeper(scenario, table, st.max_step_deg)
    bad, clear, lowest = lag_check(sweep, pairs, np.full(len(pairs), -skew_s),
                                   np.full(len(pairs), skew_s), st)
    ids = scenario.positioners.ids
    violations = tuple(SkewViolation(int(ids[pairs[p, 0]]), int(ids[pairs[p, 1]]),
                                     float(bad[p]), float(clear[p]))
                       for p in np.flatnonzero(~np.isnan(bad)))
    return SkewResult(skew_s, violations, lowest, sweep.count, time.perf_counter() - t0)


def lag_check(sweep: LagSweeper, pairs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              st: SkewSettings) -> tuple[np.ndarray, np.ndarray, float]:
    """Is each pair (P, 2) clear at every lag (its second row started that much later
    than its first) in [lo[p], hi[p]] s? Returns bad (P,): a lag found with a
    collision or left unproven (NaN: clear), its clearance (P,) mm (NaN: unproven or
    clear), and the lowest clearance seen. See :func:`lag_bounds` for the lowest and
    highest colliding lags sampled."""
    bad, clear, _, _, lowest = _lag_search(sweep, pairs, lo, hi, st)
    return bad, clear, lowest


def lag_bounds(sweep: LagSweeper, pairs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               st: SkewSettings) -> tuple[np.ndarray, np.ndarray]:
    """(P,) s each: the lowest and highest lag in [lo[p], hi[p]] found to collide (or
    left unproven) for each pair; NaN where the pair is clear over the interval."""
    _, _, first, last, _ = _lag_search(sweep, pairs, lo, hi, st)
    return first, last


def _lag_search(sweep: LagSweeper, pairs: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                st: SkewSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                           float]:
    bad, clear = np.full(len(pairs), np.nan), np.full(len(pairs), np.nan)
    first, last = np.full(len(pairs), np.nan), np.full(len(pairs), np.nan)
    if not len(pairs):
        return bad, clear, first, last, np.inf
    speed = sweep.speed[pairs[:, 1]]
    f = np.linspace(0.0, 1.0, st.initial_lags)
    lags = lo[:, None] + f[None, :] * (hi - lo)[:, None]                 # (P, L)
    owner = np.repeat(np.arange(len(pairs)), len(f))
    c = sweep(pairs[owner], lags.ravel()).reshape(lags.shape)
    lowest = float(c.min())
    for p in range(len(pairs)):
        neg = np.flatnonzero(c[p] < 0)
        if neg.size:
            bad[p], clear[p] = lags[p, neg[0]], c[p, neg[0]]
            first[p], last[p] = lags[p, neg[0]], lags[p, neg[-1]]
    todo = [(p, lags[p, m], lags[p, m + 1], c[p, m], c[p, m + 1], 0)
            for p in range(len(pairs)) for m in range(len(f) - 1)]
    while todo:
        todo = [x for x in todo if np.isnan(bad[x[0]]) and x[3] >= 0 and x[4] >= 0
                and x[3] + x[4] < speed[x[0]] * (x[2] - x[1])]
        for x in todo:
            if x[5] >= st.max_depth and np.isnan(bad[x[0]]):
                bad[x[0]] = first[x[0]] = last[x[0]] = 0.5 * (x[1] + x[2])
        todo = [x for x in todo if x[5] < st.max_depth]
        if not todo:
            break
        mids = np.array([0.5 * (x[1] + x[2]) for x in todo])
        cm = sweep(pairs[[x[0] for x in todo]], mids)
        lowest = min(lowest, float(cm.min()))
        nxt = []
        for x, lag, value in zip(todo, mids, cm, strict=True):
            p, a, b, ca, cb, depth = x
            if value < 0 and np.isnan(bad[p]):
                bad[p], clear[p] = lag, value
                first[p] = last[p] = lag
            nxt += [(p, a, lag, ca, value, depth + 1), (p, lag, b, value, cb, depth + 1)]
        todo = nxt
    return bad, clear, first, last, lowest


class LagSweeper:
    """The verifier's pair sweep of ``table`` with the second row of each pair
    started ``lag`` s later than the first (both shifted so that no time is negative).
    ``speed`` (N,) mm/s: :func:`arm_speed` per scenario row."""

    def __init__(self, scenario: Scenario, table: CommandTable, max_step_deg: float) -> None:
        where = {int(pid): k for k, pid in enumerate(table.ids)}
        col = np.array([where[int(pid)] for pid in scenario.positioners.ids])
        self.lo, self.hi = table.offsets[col], table.offsets[col + 1]
        self.t, self.q = table.t_s, table.q_deg
        self.geo = kernel_arms(scenario.positioners)
        self.max_step = max_step_deg
        self.speed = arm_speed(scenario)
        self.count = 0

    def __call__(self, pairs: np.ndarray, lag: np.ndarray | float) -> np.ndarray:
        """(P,) mm: the lowest clearance of each pair over the whole motion, at its
        lag (one for all, or (P,))."""
        lag = np.broadcast_to(np.asarray(lag, dtype=float), (len(pairs),))
        rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
        shift = np.concatenate([np.maximum(0.0, -lag), np.maximum(0.0, lag)])
        counts = self.hi[rows] - self.lo[rows]
        starts = np.concatenate([[0], np.cumsum(counts)])
        index = np.repeat(self.lo[rows] - starts[:-1], counts) + np.arange(starts[-1])
        t = np.ascontiguousarray(self.t[index] + np.repeat(shift, counts))
        q = np.ascontiguousarray(self.q[index])
        lo = np.ascontiguousarray(starts[:-1], dtype=np.int64)
        hi = np.ascontiguousarray(starts[1:], dtype=np.int64)
        local = np.column_stack([np.arange(len(pairs)), np.arange(len(pairs)) + len(pairs)])
        out = np.empty((len(pairs), 5))
        samples = np.zeros(len(pairs), dtype=np.int64)
        sweep_pairs(t, q, lo, hi, np.ascontiguousarray(self.geo[rows]),
                    np.ascontiguousarray(local, dtype=np.int64), np.zeros((0, 3)),
                    self.max_step, out, samples)
        self.count += len(pairs)
        return out[:, 0]


def delayed(table: CommandTable, delays_s: np.ndarray, amax: np.ndarray) -> CommandTable:
    """``table`` with row k started about ``delays_s[k]`` (>= 0) s late: it holds its
    first knot until then, and every row holds its last knot until the new common
    makespan. A held pose becomes a knot of its own, so the knot where motion begins
    (or ends) is checked for acceleration against ``amax`` (N, 2) deg/s^2 (rows as the
    table's): a delay (and the makespan) grows where needed so that the first (last)
    segment's speed is reached from (brought to) rest within it. Returns the table."""
    lead, trail = _rest_margins(table, amax)
    delays = np.where(delays_s > 0, np.maximum(delays_s, lead), 0.0)
    last = table.t_s[table.offsets[1:] - 1] + delays
    end = float(max(last.max(), (last + np.maximum(trail, 0.0))[last < last.max()].max(
        initial=-np.inf)))
    times, poses, offsets = [], [], [0]
    for k in range(table.n):
        t, q = table.knots(k)
        t = t + delays[k]
        if delays[k] > 0:
            t, q = np.concatenate([[0.0], t]), np.concatenate([q[:1], q])
        if t[-1] < end:
            t, q = np.concatenate([t, [end]]), np.concatenate([q, q[-1:]])
        t[-1] = end
        times.append(t)
        poses.append(q)
        offsets.append(offsets[-1] + len(t))
    return CommandTable(table.ids, np.array(offsets, dtype=np.int64), np.concatenate(times),
                        np.concatenate(poses))


def _rest_margins(table: CommandTable, amax: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) s each: the least delay at which a row's first segment speed is reached
    from a held pose within ``amax``, and the least hold after its last knot that
    brings its last segment speed to rest within it (either may be negative: none)."""
    lead, trail = np.full(table.n, -np.inf), np.full(table.n, -np.inf)
    for k in range(table.n):
        t, q = table.knots(k)
        if len(t) >= 2:
            lead[k] = np.max(2 * np.abs(q[1] - q[0]) / (t[1] - t[0]) / amax[k]) - (t[1] - t[0])
            trail[k] = (np.max(2 * np.abs(q[-1] - q[-2]) / (t[-1] - t[-2]) / amax[k])
                        - (t[-1] - t[-2]))
    return lead, trail


def least_delay(table: CommandTable, amax: np.ndarray) -> np.ndarray:
    """(N,) s: the least non-zero start delay :func:`delayed` keeps for each row."""
    return np.maximum(_rest_margins(table, amax)[0], 0.0)
