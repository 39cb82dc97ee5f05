"""The training loop all three drivers share: experience in, PPO update, checkpoints and metrics out.

    training = Training(learner, Checkpoints(run_dir / "checkpoints", every=10), total_steps=1_000_000)
    training.resume()
    stopped = training.run(LocalCollection(collector), hooks, stop)

One turn: take the next update's segments from the source (``planrl train --local``: a RolloutCollector
over a vector env; the learner service: its wire intake; ``planrl serial``: a collector whose segments go
through the wire codec), build the batch, update, keep the episode returns, write a checkpoint when one
is due (every ``Checkpoints.every`` updates), then hand the metrics to the hooks: the driver's sinks
(training log, progress bar, weights broadcast, heartbeats). A checkpoint is also written at the end, and
with ``save_first`` at the start, unless one already holds that version.

Stopping: ``stop`` is checked between turns, and a stop inside the take or the update arrives there at once
(``StopSignal.interrupting``). An update cut short is dropped: the learner goes back to the last finished
version, so no checkpoint ever holds half-updated weights. So is an update whose weights or optimiser state
come out NaN or infinite (counted in ``nonfinite_updates``): they are never published or saved.

Resuming tries the newest checkpoint first; one that cannot be read (cut short, overwritten) is named with
the reason and skipped for the next older one.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import dataclasses
import logging
import random
import time
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from common.ppo.batch import batch_from_segments, episode_statistics
from common.ppo.checkpoint import (
    CheckpointReadError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
    start_from_policy,
)
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import Segment
from common.ppo.update import Learner
from common.stop import Interrupted

log = logging.getLogger("planrl.training")

RECENT_EPISODES = 100
"""Episode returns kept for the running mean a driver shows (and checkpoints carry over a resume)."""


def seed_everything(seed: int) -> None:
    """Seed torch, numpy's global generator and Python's ``random`` (a resume then restores their states)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def env_seed(seed: int, update_count: int, num_envs: int) -> int:
    """The envs' reset seed at a resume point: a fresh one per point, so a resumed run does not replay the
    episodes it already saw."""
    return seed + update_count * num_envs


@dataclasses.dataclass
class Experience:
    segments: list[Segment]
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)
    """The source's own figures for the training log (e.g. collection time), after the episode statistics."""


ExperienceSource = Callable[[int], list[Segment] | Experience | None]
"""Called with the current weights' version: the segments of the next update (an Experience when the
source has figures of its own to log), or None when too few arrived yet."""


class LocalCollection:
    """Experience from a RolloutCollector whose policy is the learner's own, so it always acts with the
    current version; times the collection for the log."""

    def __init__(self, collector: RolloutCollector) -> None:
        self.collector = collector

    def __call__(self, version: int) -> Experience:
        self.collector.policy_version = version
        started = time.perf_counter()
        segments = self.collector.collect()
        seconds = time.perf_counter() - started
        metrics = {f"episode_{key}": value for key, value in self.collector.pop_episode_info().items()}
        steps = sum(segment.length for segment in segments)
        metrics.update(collect_seconds=seconds, collect_steps_per_second=steps / seconds)
        return Experience(segments, metrics)


class Stop(Protocol):
    def is_set(self) -> bool: ...

    def interrupting(self) -> AbstractContextManager[None]:
        """A block in which a stop raises ``Interrupted`` instead of waiting for the block to end."""


class _NeverStop:
    def is_set(self) -> bool:
        return False

    def interrupting(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()


class Hooks:
    """What a driver does around the loop; each method does nothing unless a subclass says otherwise."""

    def phase(self, name: str) -> AbstractContextManager[None]:
        """Around each named phase: "collect", "batch", "update", "checkpoint" (e.g. a PhaseTimer's)."""
        return contextlib.nullcontext()

    def idle(self) -> None:
        """The source had no batch yet (called before it is asked again)."""

    def learning(self, segments: list[Segment]) -> AbstractContextManager[None]:
        """Around building the batch and updating on it."""
        return contextlib.nullcontext()

    def checkpointed(self, path: Path) -> None:
        """After a checkpoint was written to ``path``."""

    def updated(self, segments: list[Segment], metrics: dict[str, float]) -> None:
        """After an update and the checkpoint, when one was due; ``metrics`` are the log's row."""

    def dropped(self, version: int, steps: int, reason: str) -> None:
        """The update from ``version`` on ``steps`` env steps was stopped part-way and dropped."""


class Checkpoints:
    """A run's checkpoint folder: written every ``every`` updates, the newest ``keep`` files kept.

    ``extra``, ``preset`` and ``env`` are recorded in every file (common/ppo/checkpoint.py), with the
    recent episode returns. A driver that announces or checks its writes overrides ``save``.
    """

    def __init__(self, directory: str | Path, every: int = 1, keep: int = 5, extra: dict[str, Any] | None = None,
                 preset: str = "", env: dict[str, Any] | None = None) -> None:
        if every < 1:
            raise ValueError(f"every must be at least 1, got {every}")
        self.directory = Path(directory)
        self.every, self.keep = every, keep
        self.extra, self.preset, self.env = dict(extra or {}), preset, env
        self.saved_version = -1
        """The version the newest checkpoint written or resumed from holds; -1: none yet."""

    def newest(self) -> Path | None:
        return latest_checkpoint(self.directory)

    def clear(self) -> None:
        """Delete every checkpoint in the folder (start over)."""
        for old in list_checkpoints(self.directory):
            old.unlink()
        self.saved_version = -1

    def due(self, version: int) -> bool:
        return version % self.every == 0

    def save(self, learner: Learner, recent_returns: Iterable[float] = ()) -> Path | None:
        """Write the learner's state; returns the file, or None where a subclass tolerated a failed write."""
        extra = {**self.extra, "recent_returns": [float(value) for value in recent_returns]}
        path = save_checkpoint(self.directory, learner, extra, keep=self.keep, preset=self.preset, env=self.env)
        self.saved_version = learner.update_count
        return path


class ResumeError(ValueError):
    """The newest checkpoint does not fit this run (other PPO settings or format); the message names it."""


class NoReadableCheckpoint(ResumeError):
    """Checkpoints are there but none can be read; the message names each and why."""


def nonfinite_state(learner: Learner) -> str | None:
    """The first weight or optimiser tensor holding NaN or infinity, by name; None when all are finite."""
    for name, tensor in learner.policy.state_dict().items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            return f"policy.{name}"
    for index, state in learner.optimizer.state_dict()["state"].items():
        for name, tensor in state.items():
            if torch.is_tensor(tensor) and tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                return f"optimizer state {index}.{name}"
    return None


class Training:
    """The learner, its checkpoints and the env-step budget; ``run`` trains until the budget or a stop."""

    def __init__(self, learner: Learner, checkpoints: Checkpoints, total_steps: int) -> None:
        self.learner, self.checkpoints, self.total_steps = learner, checkpoints, total_steps
        self.recent_returns: collections.deque[float] = collections.deque(maxlen=RECENT_EPISODES)
        self.reward_per_step: float | None = None
        """Mean reward per env step of the last update's samples."""
        self.nonfinite_updates = 0
        """Updates dropped because they made weights or optimiser state non-finite."""
        self.unreadable: list[str] = []
        """Why each checkpoint the resume skipped could not be read."""
        self._pictures: dict[str, np.ndarray] = {}
        """The batch's stacked images, reused by every update (``batch_from_segments``)."""

    @property
    def mean_return(self) -> float | None:
        return float(np.mean(self.recent_returns)) if self.recent_returns else None

    def resume(self) -> Path | None:
        """Continue from the newest readable checkpoint (weights, optimiser, counters, RNGs, recent returns);
        returns it, or None when there is none. A checkpoint that cannot be read is logged, named with the
        reason, and the next older one is tried. ResumeError when the one read does not fit this run;
        NoReadableCheckpoint when none can be read."""
        found = list_checkpoints(self.checkpoints.directory)
        for path in reversed(found):
            try:
                extra = load_checkpoint(path, self.learner)
            except CheckpointReadError as error:
                self.unreadable.append(str(error))
                log.warning("cannot resume from %s; trying the next older checkpoint", error)
                continue
            except ValueError as error:
                raise ResumeError(f"cannot resume from {path}: {error}") from None
            self.checkpoints.saved_version = self.learner.update_count
            self.recent_returns.extend(float(value) for value in extra.get("recent_returns", []))
            return path
        if found:
            raise NoReadableCheckpoint(f"none of the {len(found)} checkpoints in {self.checkpoints.directory} can be "
                                       f"read: {'; '.join(self.unreadable)}")
        return None

    def start_from(self, path: str | Path) -> None:
        """Start from the policy in ``path`` instead of fresh weights (``start_from_policy``: weights,
        counters, learning rate, a fresh optimiser) with its recent episode returns; for a run with no
        checkpoint of its own. ValueError when it does not fit this run or has spent the budget already."""
        extra = start_from_policy(path, self.learner, self.checkpoints.env)
        if self.learner.env_steps >= self.total_steps:
            raise ValueError(f"{path} has learned from {self.learner.env_steps} env steps already, the run's budget "
                             f"is {self.total_steps}: give a larger total_steps")
        self.recent_returns.extend(float(value) for value in extra.get("recent_returns", []))

    def run(self, source: ExperienceSource, hooks: Hooks | None = None, stop: Stop | None = None,
            save_first: bool = False) -> bool:
        """Train until ``total_steps`` env steps are learned from; True when ``stop`` ended it first."""
        hooks, stop = hooks or Hooks(), stop or _NeverStop()
        learner = self.learner
        if save_first and self.checkpoints.saved_version != learner.update_count:
            self._save(hooks)
        while not stop.is_set() and learner.env_steps < self.total_steps:
            try:
                with hooks.phase("collect"), stop.interrupting():
                    experience = source(learner.update_count)
            except Interrupted:
                break
            if experience is None:
                hooks.idle()
                continue
            if not isinstance(experience, Experience):
                experience = Experience(list(experience))
            segments = experience.segments
            metrics = self._update(segments, hooks, stop)
            if metrics is None:
                if stop.is_set():
                    break
                continue  # a non-finite update, dropped: collect again with the weights of before
            for segment in segments:
                self.recent_returns.extend(segment.episode_returns.tolist())
            metrics.update(episode_statistics(segments))
            self.reward_per_step = metrics.get("reward_per_step")
            metrics.update(experience.metrics)
            # Checkpoint before the hooks publish: actors then never act with weights a resumed run lacks.
            if self.checkpoints.due(learner.update_count):
                self._save(hooks)
            hooks.updated(segments, metrics)
        if self.checkpoints.saved_version != learner.update_count:
            self._save(hooks)
        return stop.is_set()

    def _update(self, segments: list[Segment], hooks: Hooks, stop: Stop) -> dict[str, float] | None:
        """One PPO update on ``segments``; None when a stop cut it short or its result is not finite (the
        learner is then as before)."""
        learner = self.learner
        version = learner.update_count
        steps = sum(segment.length for segment in segments)
        # The finished state, to go back to: a stop may cut the update short, and its result may not be finite.
        finished = copy.deepcopy(learner.state_dict())
        try:
            with hooks.learning(segments), stop.interrupting():
                with hooks.phase("batch"):
                    batch = batch_from_segments(segments, learner.config, self._pictures)
                with hooks.phase("update"):
                    metrics = learner.update(batch)
        except Interrupted as stopped:
            learner.load_state_dict(finished)
            hooks.dropped(version, steps, str(stopped))
            return None
        broken = nonfinite_state(learner)
        if broken is not None:
            learner.load_state_dict(finished)
            self.nonfinite_updates += 1
            hooks.dropped(version, steps, f"NaN or infinity in {broken} (non-finite update "
                                          f"{self.nonfinite_updates}, never published or saved)")
            return None
        return metrics

    def _save(self, hooks: Hooks) -> None:
        with hooks.phase("checkpoint"):
            path = self.checkpoints.save(self.learner, self.recent_returns)
        if path is not None:
            hooks.checkpointed(path)
