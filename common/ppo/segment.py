"""A rollout segment: T consecutive steps of ONE env, the unit of experience actors send to the learner.

``Segment`` is the wire's ``Rollout`` (common/wire/rollout.py, where its fields are defined and explained):
one definition for the collector that builds it, the batch builder that learns from it and the codec that
sends it, so nothing is copied between two records and a rollout is checked once, when it comes off the
wire. The events it records are coded by ``event_code``.
"""

from __future__ import annotations

from common.events import EVENTS, TerminalEvent
from common.wire.rollout import Rollout

__all__ = ["EVENTS", "Segment", "event_code", "event_name"]


def event_code(event: str | None) -> int:
    """The int8 code of a TerminalEvent name (None → 0)."""
    if event is None:
        return 0
    try:
        return EVENTS.index(event) + 1  # type: ignore[arg-type]
    except ValueError:
        raise ValueError(f"unknown terminal event {event!r}; known: {', '.join(EVENTS)}") from None


def event_name(code: int) -> TerminalEvent | None:
    """Inverse of ``event_code``."""
    if code == 0:
        return None
    if not 1 <= code <= len(EVENTS):
        raise ValueError(f"event code {code} is outside 0..{len(EVENTS)}")
    return EVENTS[code - 1]


Segment = Rollout
"""PPO's name for a rollout (common.wire.rollout.Rollout)."""
