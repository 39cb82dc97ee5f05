"""The events that end a training episode: named by the world's rules, coded on the wire, keyed by PPO's
exploration prior. Kept apart so that none of those layers imports another for a name."""

from __future__ import annotations

from typing import Literal

TerminalEvent = Literal["collision", "red_light", "stop_sign", "route_deviation", "blocked"]

EVENTS: tuple[TerminalEvent, ...] = ("collision", "red_light", "stop_sign", "route_deviation", "blocked")
"""Every TerminalEvent, in code order (PPO's ``event_code``: index + 1, 0 for none)."""
