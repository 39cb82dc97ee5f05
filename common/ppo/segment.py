"""A rollout segment: T consecutive steps of ONE env, the unit of experience actors send to the learner.

Time runs along the first axis of every array. Step t holds the observation the policy saw, the unit
action it took (in (0, 1), what PPO scores), its log-prob and value estimate, and what the env answered.
An episode that ends at step t is ``terminated[t]`` (a real end: no bootstrap) or ``truncated[t]`` (a time
limit: bootstrap from ``truncation_values[t]``, the value of the final observation). ``events[t]`` names
the TerminalEvent that ended it, coded by ``event_code``. The step after the last one is valued by
``bootstrap_value`` so GAE can run to the segment's end.

Consecutive segments of one env share (actor_id, env_index) and have increasing ``sequence`` numbers,
which lets the batch builder follow an episode (and its exploration tags) across segment boundaries.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from common.events import EVENTS, TerminalEvent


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


@dataclasses.dataclass
class Segment:
    """T consecutive steps of one env (see the module docstring for the meaning of each field)."""

    observations: dict[str, np.ndarray]
    """Observation arrays (T, ...) by key ("bev", "measurements"; "obs" for a flat Box)."""
    unit_actions: np.ndarray
    """(T, A) float32 in (0, 1)."""
    log_probs: np.ndarray
    """(T,) float32, behaviour policy, summed over action dimensions."""
    values: np.ndarray
    """(T,) float32, behaviour value estimates."""
    rewards: np.ndarray
    """(T,) float32."""
    terminated: np.ndarray
    """(T,) bool: the episode really ended after this step (no bootstrap)."""
    truncated: np.ndarray
    """(T,) bool: the episode was cut after this step (bootstrap from truncation_values)."""
    events: np.ndarray
    """(T,) int8 event codes (``event_code``), set on the step that ended an episode, else 0."""
    truncation_values: np.ndarray
    """(T,) float32: value of the final observation where truncated, else 0."""
    bootstrap_value: float
    """Value of the observation after the last step."""
    policy_version: int
    """Version (learner update count) of the weights that acted."""
    actor_id: str
    env_index: int
    sequence: int
    """Per (actor_id, env_index), increasing by one per segment."""
    episode_returns: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.float32))
    """(K,) undiscounted returns of the K episodes that ended inside this segment."""
    episode_lengths: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    """(K,) their lengths in steps."""
    event_counts: dict[str, int] = dataclasses.field(default_factory=dict)
    """How many episodes each TerminalEvent ended inside this segment."""

    def __post_init__(self) -> None:
        length = len(self.rewards)
        for name in ("unit_actions", "log_probs", "values", "terminated", "truncated", "events", "truncation_values"):
            if len(getattr(self, name)) != length:
                raise ValueError(f"Segment.{name} has {len(getattr(self, name))} steps, rewards has {length}")
        for key, array in self.observations.items():
            if len(array) != length:
                raise ValueError(f"Segment.observations[{key!r}] has {len(array)} steps, rewards has {length}")
        if np.any(self.terminated & self.truncated):
            raise ValueError("a step cannot be both terminated and truncated")

    @property
    def length(self) -> int:
        return len(self.rewards)
