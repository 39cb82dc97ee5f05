"""The messages PlanRL services exchange over zenoh, one frozen dataclass per kind (DESIGN.md §5).

These classes are the wire's own definition; the rollout's (rollout.py) is also PPO's Segment, one
definition of its fields for the collector, the batch builder and the wire.

Every message travels inside an envelope (codec.py) carrying ``ENVELOPE_VERSION`` (the envelope's own
format), its ``kind``, and the version of that kind's definition (each class's ``VERSION``); a receiver
built for another version of either rejects the message instead of guessing. A kind's ``VERSION`` is
bumped whenever its fields or their meaning change. Arrays are numpy arrays here and raw bytes with dtype
and shape on the wire. Each class checks its own invariants in ``__post_init__``, so a message that
decodes is also a message that makes sense (shapes agree, numbers are finite); a Rollout, built by the
thousand per second by actors, is checked once, when it comes off the wire (``check_rollout``).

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
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from common.wire.checks import WIRE_DTYPES, WireError, check_array, check_finite, check_int, check_text
from common.wire.rollout import Rollout

__all__ = ["WIRE_DTYPES", "WireError", "Rollout", "Weights", "CheckpointAnnouncement", "EvaluationResult",
           "Heartbeat", "RouteClaim", "RouteScore", "Message", "ENVELOPE_VERSION"]

ENVELOPE_VERSION = 2
"""Version of the envelope's own format (codec.py); 2 added the per-kind ``version``."""


@dataclasses.dataclass(frozen=True, eq=False)
class Weights:
    """A policy at one version: its settings and its parameters (``policy.state_dict()`` as numpy arrays).
    The one form a policy takes as bytes (common/wire/tensors.py): broadcast to actors, sent to route
    workers, and kept inside checkpoint files."""

    VERSION: ClassVar[int] = 2
    """2: the policy's settings travel with its parameters."""

    version: int
    """Number of PPO updates behind these weights; actors tag their segments with it."""
    arrays: Mapping[str, np.ndarray]
    policy: Mapping[str, Any]
    """The policy's settings (its ``PolicyConfig`` as a table), so the bytes alone rebuild the network."""
    env_steps: int = 0
    """Env steps the learner had consumed when it made them."""

    def __post_init__(self) -> None:
        check_int("version", self.version)
        check_int("env_steps", self.env_steps)
        if not isinstance(self.policy, Mapping) or not self.policy:
            raise WireError("policy: expected a non-empty table of the policy's settings")
        if not isinstance(self.arrays, Mapping) or not self.arrays:
            raise WireError("arrays: expected a non-empty mapping of named arrays")
        for name, array in self.arrays.items():
            check_text("weight name", name)
            check_array(f"arrays[{name}]", array)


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
        check_int("step", self.step)
        check_int("version", self.version)
        check_text("path", self.path)
        check_finite("created", self.created)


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
        check_int("step", self.step)
        check_int("version", self.version)
        check_text("checkpoint", self.checkpoint)
        check_text("suite", self.suite)
        if not isinstance(self.metrics, Mapping):
            raise WireError("metrics: expected a mapping of names to numbers")
        for name, value in self.metrics.items():
            check_text("metric name", name)
            check_finite(f"metrics[{name}]", value)
        if not isinstance(self.routes, tuple):
            raise WireError("routes: expected a tuple of records")
        for index, record in enumerate(self.routes):
            if not isinstance(record, Mapping):
                raise WireError(f"routes[{index}]: expected a mapping")
            for name, value in record.items():
                check_text(f"routes[{index}] field name", name)
                if not isinstance(value, str):
                    check_finite(f"routes[{index}][{name}]", value)
        check_finite("evaluated_at", self.evaluated_at)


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
        check_text("service", self.service)
        check_text("instance", self.instance)
        check_finite("time", self.time)
        if not isinstance(self.status, Mapping):
            raise WireError("status: expected a mapping")
        for name, value in self.status.items():
            check_text("status name", name)
            if not isinstance(value, str):
                check_finite(f"status[{name}]", value)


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
        check_int("step", self.step)
        check_int("version", self.version)
        check_text("checkpoint", self.checkpoint)
        check_text("suite", self.suite)
        _check_acting(self.acting)
        check_int("route_index", self.route_index)
        check_int("seed", self.seed)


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
        check_int("step", self.step)
        check_text("suite", self.suite)
        _check_acting(self.acting)
        check_int("route_index", self.route_index)
        check_text("evaluator", self.evaluator)
        if not isinstance(self.record, Mapping):
            raise WireError("record: expected a mapping")
        for name, value in self.record.items():
            check_text("record field name", name)
            if not isinstance(value, str):
                check_finite(f"record[{name}]", value)


Message = Rollout | Weights | CheckpointAnnouncement | EvaluationResult | Heartbeat | RouteClaim | RouteScore
