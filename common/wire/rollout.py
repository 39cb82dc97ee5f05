"""A rollout: T consecutive steps of ONE env, the unit of experience actors send to the learner.

This is the one definition of its fields. PPO collects, batches and learns from this class (it is
``common.ppo.segment.Segment`` there) and the codec sends every field of it, so nothing is copied from one
record to another; a field added here travels, and ``VERSION`` is bumped with it.

Time runs along the first axis of every array. Step t holds the observation the policy saw, the unit
action it took (in (0, 1), what PPO scores), its log-prob and value estimate, and what the env answered.
An episode that ends at step t is ``terminated[t]`` (a real end: no bootstrap) or ``truncated[t]`` (a time
limit: bootstrap from ``truncation_values[t]``, the value of the final observation). ``events[t]`` names
the TerminalEvent that ended it (0, or a 1-based index into ``common.events.EVENTS``). The step after the
last one is valued by ``bootstrap_value`` so GAE can run to the segment's end. Consecutive segments of one
env share (actor_id, env_index) and have increasing ``sequence`` numbers, which lets the batch builder
follow an episode (and its exploration tags) across segment boundaries.

Built by the process's own code (the actor's collector, tests) a rollout is not checked; one that comes
off the wire is checked once, by ``check_rollout`` in the decoder: the invariants any rollout has (dtypes,
agreeing shapes, finite numbers, unit actions within [0, 1], known events), and, where the receiver says
what it expects (``RolloutBounds``: its spaces, the actors' segment length, the largest numbers an env or
policy of the run produces), those too.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from common.events import EVENTS
from common.wire.checks import WireError, check_array, check_dtype, check_finite, check_int, check_text

EVENT_COUNT = len(EVENTS)
"""Rollout.events holds 0 (no event) or a 1-based index into common.events.EVENTS."""


def _array(kinds: str, shape: str, bound: str = "", empty: str = "") -> Any:
    """A field holding an array of dtype ``kinds`` and ``shape`` ("T": one per step, "TA": one row per
    step, "K": one per episode ended inside), within ``RolloutBounds``' field ``bound`` where named."""
    metadata = {"kinds": kinds, "shape": shape, "bound": bound}
    if empty:
        return dataclasses.field(default_factory=lambda: np.zeros(0, empty), metadata=metadata)
    return dataclasses.field(metadata=metadata)


@dataclasses.dataclass(frozen=True, eq=False)
class Rollout:
    """T consecutive steps of one env ("rollout" on the wire; see the module docstring). Frozen, but its
    arrays are shared with whatever built it, not copied: 15x192x192 BEV frames are too large to copy."""

    VERSION: ClassVar[int] = 2
    """2: the wire's own class instead of PPO's Segment; since then one class for both (fields unchanged)."""

    observations: Mapping[str, np.ndarray]
    """Observation arrays (T, ...) by key ("bev", "measurements"; "obs" for a flat Box)."""
    unit_actions: np.ndarray = _array("f", "TA")
    """(T, A) float32 in (0, 1)."""
    log_probs: np.ndarray = _array("f", "T", "max_abs_log_prob")
    """(T,) float32, behaviour policy, summed over action dimensions."""
    values: np.ndarray = _array("f", "T", "max_abs_value")
    """(T,) float32, behaviour value estimates."""
    rewards: np.ndarray = _array("f", "T", "max_abs_reward")
    """(T,) float32."""
    terminated: np.ndarray = _array("b", "T")
    """(T,) bool: the episode really ended after this step (no bootstrap)."""
    truncated: np.ndarray = _array("b", "T")
    """(T,) bool: the episode was cut after this step (bootstrap from truncation_values)."""
    events: np.ndarray = _array("iu", "T")
    """(T,) int8 event codes (``common.ppo.segment.event_code``), set on the step that ended an episode, else 0."""
    truncation_values: np.ndarray = _array("f", "T", "max_abs_value")
    """(T,) float32: value of the final observation where truncated, else 0."""
    bootstrap_value: float = dataclasses.field(metadata={"bound": "max_abs_value"})
    """Value of the observation after the last step."""
    policy_version: int = dataclasses.field()
    """Version (learner update count) of the weights that acted."""
    actor_id: str = dataclasses.field()
    env_index: int = dataclasses.field()
    sequence: int = dataclasses.field()
    """Per (actor_id, env_index), increasing by one per segment."""
    episode_returns: np.ndarray = _array("f", "K", "max_abs_episode_return", empty="float32")
    """(K,) undiscounted returns of the K episodes that ended inside this segment."""
    episode_lengths: np.ndarray = _array("iu", "K", empty="int64")
    """(K,) their lengths in steps."""
    event_counts: Mapping[str, int] = dataclasses.field(default_factory=dict)
    """How many episodes each TerminalEvent ended inside this segment."""

    @property
    def length(self) -> int:
        return len(self.rewards)


FIELDS = tuple(dataclasses.fields(Rollout))
ARRAY_FIELDS = tuple(field.name for field in FIELDS if "kinds" in field.metadata)
"""The fields that are arrays (observations apart): the codec packs each as raw bytes."""
SCALAR_FIELDS = tuple(field.name for field in FIELDS if field.name not in ARRAY_FIELDS and field.name != "observations")


@dataclasses.dataclass(frozen=True)
class RolloutBounds:
    """What a receiver accepts beyond any rollout's invariants (the learner's intake makes one of its
    ``IntakeLimits`` and its env's spaces)."""

    observations: Mapping[str, tuple[tuple[int, ...], str]]
    """{observation name: (per-step shape, dtype name)}."""
    action_dim: int
    """A, the columns of unit_actions."""
    max_steps: int
    """Longest rollout accepted [env steps]."""
    max_abs_reward: float
    """Bound of |rewards| (the reasons for each bound's size: common.ppo.intake.IntakeLimits)."""
    max_abs_value: float
    """Bound of |values|, |truncation_values| and |bootstrap_value|."""
    max_abs_log_prob: float
    """Bound of |log_probs|."""
    max_abs_episode_return: float
    """Bound of |episode_returns|."""


def check_rollout(rollout: Rollout, bounds: RolloutBounds | None = None) -> None:
    """WireError saying what is wrong unless ``rollout`` holds the invariants of every rollout and, with
    ``bounds``, fits them. The decoder runs it once on each rollout it reads."""
    rewards = check_array("rewards", rollout.rewards)
    if rewards.ndim != 1 or len(rewards) == 0:
        raise WireError(f"rewards: expected shape (T,) with T >= 1, got {rewards.shape}")
    if bounds is not None and len(rewards) > bounds.max_steps:
        raise WireError(f"{len(rewards)} steps, more than the segment length {bounds.max_steps}")
    _check_arrays(rollout, len(rewards))
    _check_observations(rollout.observations, len(rewards))
    _check_scalars(rollout)
    if bounds is not None:
        _check_fit(rollout, bounds)


def _check_arrays(rollout: Rollout, steps: int) -> None:
    episodes = getattr(rollout.episode_returns, "shape", None)
    for name in ARRAY_FIELDS:
        field = Rollout.__dataclass_fields__[name]
        array = check_array(name, getattr(rollout, name))
        check_dtype(name, array, field.metadata["kinds"])
        shape = field.metadata["shape"]
        if shape == "T" and array.shape != (steps,):
            raise WireError(f"{name}: expected shape ({steps},), got {array.shape}")
        if shape == "TA" and (array.ndim != 2 or array.shape[0] != steps or array.shape[1] == 0):
            raise WireError(f"{name}: expected shape ({steps}, A), got {array.shape}")
        if shape == "K" and (array.ndim != 1 or array.shape != episodes):
            raise WireError(f"{name}: expected shape {episodes}, one per episode as in episode_returns, got {array.shape}")
    if ((rollout.unit_actions < 0) | (rollout.unit_actions > 1)).any():
        raise WireError("unit_actions: values outside [0, 1]")
    if ((rollout.events < 0) | (rollout.events > EVENT_COUNT)).any():
        raise WireError(f"events: values outside [0, {EVENT_COUNT}]")
    if (rollout.terminated & rollout.truncated).any():
        raise WireError("a step cannot be both terminated and truncated")


def _check_observations(observations: object, steps: int) -> None:
    if not isinstance(observations, Mapping) or not observations:
        raise WireError("observations: expected a non-empty mapping of arrays")
    for name, array in observations.items():
        check_text("observation name", name)
        check_array(f"observations[{name}]", array)
        if array.ndim == 0 or array.shape[0] != steps:
            raise WireError(f"observations[{name}]: expected leading dimension {steps}, got {array.shape}")


def _check_scalars(rollout: Rollout) -> None:
    if not isinstance(rollout.event_counts, Mapping):
        raise WireError("event_counts: expected a mapping of event names to counts")
    for name, count in rollout.event_counts.items():
        if name not in EVENTS:
            raise WireError(f"event_counts: unknown event {name!r}")
        check_int(f"event_counts[{name}]", count)
    check_finite("bootstrap_value", rollout.bootstrap_value)
    check_int("policy_version", rollout.policy_version)
    check_text("actor_id", rollout.actor_id)
    check_int("env_index", rollout.env_index)
    check_int("sequence", rollout.sequence)


def _check_fit(rollout: Rollout, bounds: RolloutBounds) -> None:
    """The receiver's spaces, and numbers within the bounds (already known to be finite)."""
    if set(rollout.observations) != set(bounds.observations):
        raise WireError(f"observations {sorted(rollout.observations)}, expected {sorted(bounds.observations)}")
    for name, (shape, dtype) in bounds.observations.items():
        array = rollout.observations[name]
        if array.shape[1:] != tuple(shape) or array.dtype.name != dtype:
            raise WireError(
                f"observations[{name}]: per-step {array.shape[1:]} {array.dtype}, expected {tuple(shape)} {dtype}"
            )
    if rollout.unit_actions.shape[1] != bounds.action_dim:
        raise WireError(f"unit_actions: {rollout.unit_actions.shape[1]} dimensions, expected {bounds.action_dim}")
    for field in FIELDS:
        if field.metadata.get("bound"):
            values, bound = np.abs(np.asarray(getattr(rollout, field.name))), getattr(bounds, field.metadata["bound"])
            if values.size and float(values.max()) > bound:
                raise WireError(f"{field.name}: |value| up to {float(values.max()):.3g}, beyond the bound {bound:g}")
