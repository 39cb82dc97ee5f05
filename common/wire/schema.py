"""The messages PlanRL services exchange over zenoh, one frozen dataclass per kind (DESIGN.md §5).

Every message travels inside an envelope carrying ``SCHEMA_VERSION`` and its ``kind`` (codec.py); a
receiver built for another version rejects it instead of guessing. Arrays are numpy arrays here and raw
bytes with dtype and shape on the wire. Each class checks its own invariants in ``__post_init__`` (the
rollout, which is PPO's own ``Segment``, in ``check_rollout``) so a message that decodes is also a
message that makes sense (shapes agree, numbers are finite).

- ``Segment`` (common.ppo.segment): one env's T consecutive steps from an actor ("rollout" on the wire).
- ``Weights``: the policy's state_dict at one version, broadcast by the learner.
- ``CheckpointAnnouncement``: the learner wrote a checkpoint file.
- ``EvaluationResult``: the evaluator's scores for one checkpoint.
- ``Heartbeat``: a service's periodic status, for progress displays.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from common.ppo.segment import EVENTS, Segment

SCHEMA_VERSION = 1
"""Bumped whenever a message's fields or their meaning change; receivers reject other versions."""

EVENT_COUNT = len(EVENTS)
"""Segment.events holds 0 (no event) or a 1-based index into common.ppo.segment.EVENTS."""

WIRE_DTYPES = frozenset(
    {"bool", "uint8", "int8", "int16", "int32", "int64", "uint16", "uint32", "float16", "float32", "float64"}
)
"""Array dtypes allowed on the wire; anything else (object, strings, structured) is refused."""


class WireError(ValueError):
    """A message is malformed, truncated, oversized, of another schema version, or inconsistent."""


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


def check_rollout(fields: Mapping[str, Any]) -> None:
    """Raise WireError unless the fields of a rollout (a ``common.ppo.segment.Segment``: one env's T
    consecutive steps) make sense on the wire: arrays of allowed dtypes with agreeing shapes, finite
    numbers, unit actions in [0, 1], known event codes and names. Checked on encode and, before the
    Segment is built, on decode."""
    steps = _check_array("rewards", fields["rewards"])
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
        array = _check_array(name, fields[name])
        _check_dtype(name, array, kinds)
        if array.shape != (length,):
            raise WireError(f"{name}: expected shape ({length},), got {array.shape}")
    actions = _check_array("unit_actions", fields["unit_actions"])
    _check_dtype("unit_actions", actions, "f")
    if actions.ndim != 2 or actions.shape[0] != length or actions.shape[1] == 0:
        raise WireError(f"unit_actions: expected shape ({length}, A), got {actions.shape}")
    if ((actions < 0) | (actions > 1)).any():
        raise WireError("unit_actions: values outside [0, 1]")
    if ((fields["events"] < 0) | (fields["events"] > EVENT_COUNT)).any():
        raise WireError(f"events: values outside [0, {EVENT_COUNT}]")
    if not isinstance(fields["observations"], Mapping) or not fields["observations"]:
        raise WireError("observations: expected a non-empty mapping of arrays")
    for name, array in fields["observations"].items():
        _check_text("observation name", name)
        _check_array(f"observations[{name}]", array)
        if array.ndim == 0 or array.shape[0] != length:
            raise WireError(f"observations[{name}]: expected leading dimension {length}, got {array.shape}")
    returns = _check_array("episode_returns", fields["episode_returns"])
    lengths = _check_array("episode_lengths", fields["episode_lengths"])
    _check_dtype("episode_returns", returns, "f")
    _check_dtype("episode_lengths", lengths, "iu")
    if returns.ndim != 1 or lengths.shape != returns.shape:
        raise WireError(f"episode_returns {returns.shape} and episode_lengths {lengths.shape}: need equal (K,)")
    if not isinstance(fields["event_counts"], Mapping):
        raise WireError("event_counts: expected a mapping of event names to counts")
    for name, count in fields["event_counts"].items():
        if name not in EVENTS:
            raise WireError(f"event_counts: unknown event {name!r}")
        _check_int(f"event_counts[{name}]", count)
    _check_finite("bootstrap_value", fields["bootstrap_value"])
    _check_int("policy_version", fields["policy_version"])
    _check_text("actor_id", fields["actor_id"])
    _check_int("env_index", fields["env_index"])
    _check_int("sequence", fields["sequence"])


def check_spec(segment: Segment, observation_spec: Mapping[str, tuple[tuple[int, ...], str]], action_dim: int) -> None:
    """Raise WireError unless the observations are ``{name: (per-step shape, dtype)}`` and A = action_dim.

    The schema cannot know the env; the learner calls this with the spec of its observation space so a
    segment from a differently configured actor is refused instead of crashing the update.
    """
    if set(segment.observations) != set(observation_spec):
        raise WireError(f"observations {sorted(segment.observations)}, expected {sorted(observation_spec)}")
    for name, (shape, dtype) in observation_spec.items():
        array = segment.observations[name]
        if array.shape[1:] != tuple(shape) or array.dtype.name != dtype:
            raise WireError(
                f"observations[{name}]: per-step {array.shape[1:]} {array.dtype}, expected {tuple(shape)} {dtype}"
            )
    if segment.unit_actions.shape[1] != action_dim:
        raise WireError(f"unit_actions: {segment.unit_actions.shape[1]} dimensions, expected {action_dim}")


@dataclasses.dataclass(frozen=True, eq=False)
class Weights:
    """The policy's parameters at one version (``policy.state_dict()`` as numpy arrays)."""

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


Message = Segment | Weights | CheckpointAnnouncement | EvaluationResult | Heartbeat
