"""The messages PlanRL services exchange over zenoh, one frozen dataclass per kind (DESIGN.md §5).

These classes are the wire's own definition, apart from the code that makes or uses the messages: PPO's
``Segment`` becomes a ``Rollout`` at the actor (``Rollout.of``) and one again at the learner
(``Segment(**rollout.to_dict())``), so a field added to Segment stays off the wire, and one removed from
it fails at that conversion instead of silently changing the format.

Every message travels inside an envelope (codec.py) carrying ``ENVELOPE_VERSION`` (the envelope's own
format), its ``kind``, and the version of that kind's definition (each class's ``VERSION``); a receiver
built for another version of either rejects the message instead of guessing. A kind's ``VERSION`` is
bumped whenever its fields or their meaning change. Arrays are numpy arrays here and raw bytes with dtype
and shape on the wire. Each class checks its own invariants in ``__post_init__``, so a message that
decodes is also a message that makes sense (shapes agree, numbers are finite).

- ``Rollout``: one env's T consecutive steps from an actor.
- ``Weights``: the policy's state_dict at one version, broadcast by the learner.
- ``CheckpointAnnouncement``: the learner wrote a checkpoint file.
- ``EvaluationResult``: the evaluator's scores for one checkpoint.
- ``Heartbeat``: a service's periodic status, for progress displays.
- ``RouteClaim``: one route of a checkpoint, handed by the lead evaluator to a helper evaluator.
- ``RouteScore``: a helper's record of the route it drove.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from common.events import EVENTS

ENVELOPE_VERSION = 2
"""Version of the envelope's own format (codec.py); 2 added the per-kind ``version``."""

EVENT_COUNT = len(EVENTS)
"""Rollout.events holds 0 (no event) or a 1-based index into common.events.EVENTS."""

WIRE_DTYPES = frozenset(
    {"bool", "uint8", "int8", "int16", "int32", "int64", "uint16", "uint32", "float16", "float32", "float64"}
)
"""Array dtypes allowed on the wire; anything else (object, strings, structured) is refused."""


class WireError(ValueError):
    """A message is malformed, truncated, oversized, of another version, or inconsistent."""


def _check_array(name: str, value: object, *, finite: bool = True) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise WireError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.dtype.name not in WIRE_DTYPES:
        raise WireError(f"{name}: dtype {value.dtype} is not allowed on the wire")
    if finite and value.dtype.kind == "f" and not np.isfinite(value).all():
        raise WireError(f"{name}: contains NaN or infinity")
    return value


def _check_dtype(name: str, value: np.ndarray, kinds: str) -> None:
    if value.dtype.kind not in kinds:
        raise WireError(f"{name}: dtype {value.dtype} is not of kind {kinds!r}")


def _check_int(name: str, value: object, minimum: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise WireError(f"{name}: expected an integer >= {minimum}, got {value!r}")


def _check_finite(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise WireError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise WireError(f"{name}: {value!r} is not finite")


def _check_text(name: str, value: object) -> None:
    if not isinstance(value, str) or not value:
        raise WireError(f"{name}: expected a non-empty string, got {value!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Rollout:
    """One env's T consecutive steps from an actor ("rollout" on the wire); the fields mean what they mean
    in ``common.ppo.segment.Segment``. Frozen, but its arrays are shared with whatever built it, not
    copied: the rollout's 15x192x192 BEV frames are too large to copy for safety's sake."""

    VERSION: ClassVar[int] = 2
    """2: the wire's own class instead of PPO's Segment (same fields)."""

    observations: Mapping[str, np.ndarray]
    unit_actions: np.ndarray
    log_probs: np.ndarray
    values: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    events: np.ndarray
    truncation_values: np.ndarray
    bootstrap_value: float
    policy_version: int
    actor_id: str
    env_index: int
    sequence: int
    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    event_counts: Mapping[str, int]

    @classmethod
    def of(cls, source: object) -> Rollout:
        """The rollout of any object with these attribute names (a PPO Segment); extra attributes stay
        behind, a missing one is an error."""
        missing = [field.name for field in dataclasses.fields(cls) if not hasattr(source, field.name)]
        if missing:
            raise TypeError(f"{type(source).__name__} lacks the rollout fields {missing}")
        return cls(**{field.name: getattr(source, field.name) for field in dataclasses.fields(cls)})

    def to_dict(self) -> dict[str, Any]:
        """The fields by name, sharing (not copying) the arrays: ``Segment(**rollout.to_dict())``."""
        return {field.name: getattr(self, field.name) for field in dataclasses.fields(self)}

    def __post_init__(self) -> None:
        """Raise WireError unless arrays have allowed dtypes and agreeing shapes, numbers are finite, unit
        actions lie in [0, 1], and event codes and names are known. Runs on encode (the actor builds a
        Rollout to send one) and on decode."""
        steps = _check_array("rewards", self.rewards)
        if steps.ndim != 1 or len(steps) == 0:
            raise WireError(f"rewards: expected shape (T,) with T >= 1, got {steps.shape}")
        length = len(steps)
        for name, kinds in (
            ("log_probs", "f"),
            ("values", "f"),
            ("rewards", "f"),
            ("terminated", "b"),
            ("truncated", "b"),
            ("events", "iu"),
            ("truncation_values", "f"),
        ):
            array = _check_array(name, getattr(self, name))
            _check_dtype(name, array, kinds)
            if array.shape != (length,):
                raise WireError(f"{name}: expected shape ({length},), got {array.shape}")
        actions = _check_array("unit_actions", self.unit_actions)
        _check_dtype("unit_actions", actions, "f")
        if actions.ndim != 2 or actions.shape[0] != length or actions.shape[1] == 0:
            raise WireError(f"unit_actions: expected shape ({length}, A), got {actions.shape}")
        if ((actions < 0) | (actions > 1)).any():
            raise WireError("unit_actions: values outside [0, 1]")
        if ((self.events < 0) | (self.events > EVENT_COUNT)).any():
            raise WireError(f"events: values outside [0, {EVENT_COUNT}]")
        if not isinstance(self.observations, Mapping) or not self.observations:
            raise WireError("observations: expected a non-empty mapping of arrays")
        for name, array in self.observations.items():
            _check_text("observation name", name)
            _check_array(f"observations[{name}]", array)
            if array.ndim == 0 or array.shape[0] != length:
                raise WireError(f"observations[{name}]: expected leading dimension {length}, got {array.shape}")
        returns = _check_array("episode_returns", self.episode_returns)
        lengths = _check_array("episode_lengths", self.episode_lengths)
        _check_dtype("episode_returns", returns, "f")
        _check_dtype("episode_lengths", lengths, "iu")
        if returns.ndim != 1 or lengths.shape != returns.shape:
            raise WireError(f"episode_returns {returns.shape} and episode_lengths {lengths.shape}: need equal (K,)")
        if not isinstance(self.event_counts, Mapping):
            raise WireError("event_counts: expected a mapping of event names to counts")
        for name, count in self.event_counts.items():
            if name not in EVENTS:
                raise WireError(f"event_counts: unknown event {name!r}")
            _check_int(f"event_counts[{name}]", count)
        _check_finite("bootstrap_value", self.bootstrap_value)
        _check_int("policy_version", self.policy_version)
        _check_text("actor_id", self.actor_id)
        _check_int("env_index", self.env_index)
        _check_int("sequence", self.sequence)
        # Plain Python numbers from here on (an actor's may be numpy scalars, a forged message's an int
        # bootstrap value), so both ends see the same types.
        object.__setattr__(self, "bootstrap_value", float(self.bootstrap_value))
        for name in ("policy_version", "env_index", "sequence"):
            object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "event_counts", {name: int(count) for name, count in self.event_counts.items()})


def check_spec(rollout: Rollout, observation_spec: Mapping[str, tuple[tuple[int, ...], str]], action_dim: int) -> None:
    """Raise WireError unless the observations are ``{name: (per-step shape, dtype)}`` and A = action_dim.

    The schema cannot know the env; the learner calls this with the spec of its observation space so a
    rollout from a differently configured actor is refused instead of crashing the update.
    """
    if set(rollout.observations) != set(observation_spec):
        raise WireError(f"observations {sorted(rollout.observations)}, expected {sorted(observation_spec)}")
    for name, (shape, dtype) in observation_spec.items():
        array = rollout.observations[name]
        if array.shape[1:] != tuple(shape) or array.dtype.name != dtype:
            raise WireError(
                f"observations[{name}]: per-step {array.shape[1:]} {array.dtype}, expected {tuple(shape)} {dtype}"
            )
    if rollout.unit_actions.shape[1] != action_dim:
        raise WireError(f"unit_actions: {rollout.unit_actions.shape[1]} dimensions, expected {action_dim}")


@dataclasses.dataclass(frozen=True, eq=False)
class Weights:
    """The policy's parameters at one version (``policy.state_dict()`` as numpy arrays)."""

    VERSION: ClassVar[int] = 1

    version: int
    """Number of PPO updates behind these weights; actors tag their segments with it."""
    arrays: Mapping[str, np.ndarray]
    env_steps: int = 0
    """Env steps the learner had consumed when it made them."""

    def __post_init__(self) -> None:
        _check_int("version", self.version)
        _check_int("env_steps", self.env_steps)
        if not isinstance(self.arrays, Mapping) or not self.arrays:
            raise WireError("arrays: expected a non-empty mapping of named arrays")
        for name, array in self.arrays.items():
            _check_text("weight name", name)
            _check_array(f"arrays[{name}]", array)


@dataclasses.dataclass(frozen=True)
class CheckpointAnnouncement:
    """The learner wrote a checkpoint; the evaluator reads it from the shared checkpoint directory."""

    VERSION: ClassVar[int] = 1

    step: int
    """Env steps consumed when it was written: the budget axis (paper: best within 10M)."""
    version: int
    """Policy version (PPO updates) of the checkpoint's weights."""
    path: str
    """Checkpoint file as the learner sees it; services share the directory (deploy: a volume)."""
    created: float
    """Unix time [s]."""

    def __post_init__(self) -> None:
        _check_int("step", self.step)
        _check_int("version", self.version)
        _check_text("path", self.path)
        _check_finite("created", self.created)


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    """One checkpoint's scores on a route suite."""

    VERSION: ClassVar[int] = 1

    step: int
    version: int
    checkpoint: str
    suite: str
    metrics: Mapping[str, float]
    """Suite summary: the paper's table columns (driving_score, route_completion, ...) or, for a toy env,
    mean_return and mean_length."""
    routes: tuple[Mapping[str, float | int | str], ...] = ()
    """Per route or episode records."""
    evaluated_at: float = 0.0
    """Unix time [s]."""

    def __post_init__(self) -> None:
        _check_int("step", self.step)
        _check_int("version", self.version)
        _check_text("checkpoint", self.checkpoint)
        _check_text("suite", self.suite)
        if not isinstance(self.metrics, Mapping):
            raise WireError("metrics: expected a mapping of names to numbers")
        for name, value in self.metrics.items():
            _check_text("metric name", name)
            _check_finite(f"metrics[{name}]", value)
        if not isinstance(self.routes, tuple):
            raise WireError("routes: expected a tuple of records")
        for index, record in enumerate(self.routes):
            if not isinstance(record, Mapping):
                raise WireError(f"routes[{index}]: expected a mapping")
            for name, value in record.items():
                _check_text(f"routes[{index}] field name", name)
                if not isinstance(value, str):
                    _check_finite(f"routes[{index}][{name}]", value)
        _check_finite("evaluated_at", self.evaluated_at)


@dataclasses.dataclass(frozen=True)
class Heartbeat:
    """A service's periodic status; the ``planrl up`` display shows these."""

    VERSION: ClassVar[int] = 1

    service: str
    """"learner", "actor" or "evaluator"."""
    instance: str
    time: float
    """Unix time [s]."""
    status: Mapping[str, float | int | str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_text("service", self.service)
        _check_text("instance", self.instance)
        _check_finite("time", self.time)
        if not isinstance(self.status, Mapping):
            raise WireError("status: expected a mapping")
        for name, value in self.status.items():
            _check_text("status name", name)
            if not isinstance(value, str):
                _check_finite(f"status[{name}]", value)


ACTINGS = ("mode", "sampled")
"""How an evaluated policy acts: by its distributions' mode, or by sampled actions."""


def _check_acting(value: object) -> None:
    if value not in ACTINGS:
        raise WireError(f"acting: expected one of {ACTINGS}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class RouteClaim:
    """One route of a checkpoint's suite, to drive and send back as a RouteScore (evaluators sharing a run)."""

    VERSION: ClassVar[int] = 1

    step: int
    version: int
    checkpoint: str
    """Checkpoint file as the learner announced it; helpers read it from their shared checkpoint folder."""
    suite: str
    acting: str
    route_index: int
    seed: int
    """The suite's seed: the route is reset with seed + route_index, whoever drives it."""

    def __post_init__(self) -> None:
        _check_int("step", self.step)
        _check_int("version", self.version)
        _check_text("checkpoint", self.checkpoint)
        _check_text("suite", self.suite)
        _check_acting(self.acting)
        _check_int("route_index", self.route_index)
        _check_int("seed", self.seed)


@dataclasses.dataclass(frozen=True)
class RouteScore:
    """The record of one claimed route, from the evaluator that drove it."""

    VERSION: ClassVar[int] = 1

    step: int
    suite: str
    acting: str
    route_index: int
    evaluator: str
    record: Mapping[str, float | int | str]

    def __post_init__(self) -> None:
        _check_int("step", self.step)
        _check_text("suite", self.suite)
        _check_acting(self.acting)
        _check_int("route_index", self.route_index)
        _check_text("evaluator", self.evaluator)
        if not isinstance(self.record, Mapping):
            raise WireError("record: expected a mapping")
        for name, value in self.record.items():
            _check_text("record field name", name)
            if not isinstance(value, str):
                _check_finite(f"record[{name}]", value)


Message = Rollout | Weights | CheckpointAnnouncement | EvaluationResult | Heartbeat | RouteClaim | RouteScore
