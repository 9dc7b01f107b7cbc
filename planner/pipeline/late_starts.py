"""A plan robust to late starts (``plan --skew-s S``).

Each positioner keeps the motion the plan gave it and gets a start offset ``o_i >= 0``
(it holds its start pose until then). A pair (j, i) is robust when it is clear at every
lag ``l`` (i started ``l`` after j) in ``[o_i - o_j - S, o_i - o_j + S]``, which
:func:`planner.skew.lag_check` certifies over the whole interval. Positioners are
placed one by one in the order they start moving; each takes the offset nearest its
nominal one (the plan as it is) at which it is robust against every neighbour
already placed, searched later and earlier: where lags in the interval collide, the
offset jumps past the last (first) of them and the check repeats. Far enough either
way a positioner moves while its neighbours rest, so the search ends, robust or
(where it meets their rest poses too) not: then there is no table, since a plan that
is not robust is not what was asked for. A positioner that finds no offset keeps its
nominal one, and the neighbours it meets there are placed again after it (at most
:attr:`LateStartSettings.turns` times each). Offsets are finally shifted so the first
start is at 0.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..io.export import CommandTable
from ..model.errors import SettingsError
from ..model.neighbours import neighbour_graph
from ..model.scenario import Scenario
from ..skew import (
    LagSweeper,
    SkewResult,
    SkewSettings,
    delayed,
    lag_bounds,
    least_delay,
    verify_skew,
)
from ..verification import VerifyResult, VerifySettings, verify


@dataclass(frozen=True)
class LateStartSettings:
    """skew_s: the latest start (s) the plan must survive (0: off); jump_s: how far
    past a colliding lag an offset moves (s); turns: how many times a positioner may be
    placed again (when a later one finds no offset, the neighbours it meets are placed
    again after it); check: the lag check's settings."""

    skew_s: float = 0.0
    jump_s: float = 1e-3
    turns: int = 3
    check: SkewSettings = field(default_factory=SkewSettings)

    def __post_init__(self) -> None:
        if self.skew_s < 0:
            raise SettingsError("skew_s", self.skew_s, "must be >= 0")
        if not self.jump_s > 0:
            raise SettingsError("jump_s", self.jump_s, "must be > 0")


@dataclass(frozen=True)
class Robust:
    """The outcome: table (None where no offsets made it robust), its verification
    and lag check, offsets (N,) s per table row, detail."""

    table: CommandTable | None
    verification: VerifyResult | None
    skew: SkewResult | None
    offsets_s: np.ndarray
    detail: str


def robust_to_late_starts(scenario: Scenario, table: CommandTable, st: LateStartSettings,
                          verify_settings: VerifySettings | None = None) -> Robust:
    """``table`` with start offsets that make it robust to late starts up to
    ``st.skew_s`` (see the module docstring)."""
    s = st.skew_s
    pos = scenario.positioners
    where = {int(pid): k for k, pid in enumerate(table.ids)}
    col = np.array([where[int(pid)] for pid in pos.ids])          # scenario row -> table row
    amax = np.empty((table.n, 2))
    amax[col] = pos.amax
    least = least_delay(table, amax)[col]
    graph = neighbour_graph(pos, scenario.fiducials)
    sweep = LagSweeper(scenario, table, st.check.max_step_deg)
    start, stop = (np.nan_to_num(x[col]) for x in table.motion_spans())   # 0: never moves
    base = float(stop.max()) + s           # room to place anyone before anyone
    offset = np.full(pos.n, base)
    placed = np.zeros(pos.n, dtype=bool)
    search = _Search(sweep, st, least, base)
    queue = deque(int(i) for i in np.lexsort((pos.ids, start)))
    turns = np.zeros(pos.n, dtype=np.int64)
    while queue:
        i = queue.popleft()
        turns[i] += 1
        nb = graph.neighbours(i)
        nb = nb[placed[nb]]
        o = search.nearest(i, nb, offset, float(np.max(offset[nb] + stop[nb],
                                                         initial=base) + s))
        if o is None:
            if turns[i] > st.turns:
                met = [int(pos.ids[j]) for j in search.clashing(i, nb, offset, base)]
                return Robust(None, None, None, np.zeros(table.n), f"positioner "
                              f"{int(pos.ids[i])} meets {met or 'a neighbour'} whatever its "
                              f"start: the plan's paths leave them no lag window {2 * s:g} s "
                              f"wide (other paths are needed, not other start times)")
            # Keep it where the plan has it and place the neighbours it meets again.
            o = base
            clash = search.clashing(i, nb, offset, o)
            placed[clash] = False
            queue.extend(int(j) for j in clash)
        offset[i], placed[i] = o, True
    offset -= offset.min()
    offsets = np.empty(table.n)
    offsets[col] = offset
    cand = delayed(table, offsets, amax)
    ver = verify(scenario, cand, verify_settings)
    skew = verify_skew(scenario, cand, s, st.check) if ver.ok else None
    if not ver.ok or skew is None or not skew.ok:
        return Robust(None, ver, skew, offsets, "the offset table fails its own check")
    moved = int((offsets > 0).sum())
    return Robust(cand, ver, skew, offsets, f"robust to starts up to {s:g} s late: "
                  f"{moved} positioners start later (up to {offsets.max():.3f} s), lowest "
                  f"clearance over every lag {skew.min_clearance_mm:.3f} mm")


class _Search:
    """The start offset nearest the nominal one (``base``) at which a positioner is
    robust against its placed neighbours, searched up and down from it."""

    def __init__(self, sweep: LagSweeper, st: LateStartSettings, least: np.ndarray,
                 base: float) -> None:
        self.sweep, self.st, self.least, self.base = sweep, st, least, base

    def nearest(self, i: int, nb: np.ndarray, offset: np.ndarray,
                latest: float) -> float | None:
        """The offset of row ``i`` (None: none between 0 and ``latest``)."""
        up = self._walk(i, nb, offset, +1, latest)
        if up is not None and up == self.base:
            return up
        down = self._walk(i, nb, offset, -1, latest)
        options = [o for o in (up, down) if o is not None]
        return min(options, key=lambda o: (abs(o - self.base), o)) if options else None

    def clashing(self, i: int, nb: np.ndarray, offset: np.ndarray, o: float) -> np.ndarray:
        """The neighbours ``nb`` that row ``i`` at offset ``o`` is not robust against."""
        s = self.st.skew_s
        pairs = np.column_stack([nb, np.full(len(nb), i)])
        lag = o - offset[nb]
        lo, _ = lag_bounds(self.sweep, pairs, lag - s, lag + s, self.st.check)
        return nb[~np.isnan(lo)]

    def _walk(self, i: int, nb: np.ndarray, offset: np.ndarray, way: int,
              latest: float) -> float | None:
        s, jump = self.st.skew_s, self.st.jump_s
        pairs = np.column_stack([nb, np.full(len(nb), i)])
        o = self.base
        while 0.0 <= o <= latest + s:
            lag = o - offset[nb]
            lo, hi = lag_bounds(self.sweep, pairs, lag - s, lag + s, self.st.check)
            hit = ~np.isnan(lo)
            if not hit.any():
                return o
            o = (float(np.max(offset[nb][hit] + hi[hit])) + s + jump if way > 0
                 else float(np.min(offset[nb][hit] + lo[hit])) - s - jump)
        return None
