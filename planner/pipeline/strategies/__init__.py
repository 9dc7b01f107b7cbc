"""The strategies of the portfolio, each a :class:`planner.pipeline.strategy.Strategy`:
``direct`` (straight joint-space moves), ``scheduled`` and its variants (a space-time
schedule, its conflicts refined in time windows), ``staged`` (retract, then extend) and
the whole-field SCP refinements from three warm starts."""
from __future__ import annotations

from ..strategy import Strategy
from .direct import Direct
from .refined import Refined, RefinedBlend, RefinedStraight
from .scheduled import Scheduled, ScheduledReseeded, ScheduledSlack
from .staged import Staged


def strategy_named(name: str) -> Strategy:
    """The strategy called ``name`` (one of ``settings.STRATEGIES``)."""
    return STRATEGY_TYPES[name]()


STRATEGY_TYPES: dict[str, type[Strategy]] = {
    cls.name: cls for cls in (Direct, Scheduled, ScheduledReseeded, RefinedBlend,
                              ScheduledSlack, Staged, Refined, RefinedStraight)}

__all__ = ["STRATEGY_TYPES", "Direct", "Refined", "RefinedBlend", "RefinedStraight",
           "Scheduled", "ScheduledReseeded", "ScheduledSlack", "Staged", "strategy_named"]
