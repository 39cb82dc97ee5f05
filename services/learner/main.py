"""``planrl learner``: PPO updates on segments from any actors; weights, checkpoints and announcements out.

    planrl learner --listen tcp/127.0.0.1:7447 --set run_dir=runs/try1 --set ppo.samples_per_update=4096

Loop: take segments until one batch of ``ppo.samples_per_update`` fresh env steps is in (stale ones,
older than ``max_policy_lag`` versions, are dropped and counted), build the batch (GAE, exploration
tags), update, publish the new weights (DROP: a frozen actor never stalls the learner) and keep them
for the ``weights/latest`` queryable, write a checkpoint atomically and announce it. A restarted learner
resumes from its newest checkpoint (weights, optimiser, counters and the recent episode returns). Alive
actors are tracked by liveliness and reported.

Faults: SIGTERM or Ctrl-C during an update stops it within a minibatch; that update is dropped (its
state was never published) and the newest checkpoint holds the last finished one. A checkpoint that
cannot be written (full disk, read-only folder) is logged with its path and reason, the older ones are
kept and training goes on; after ``max_checkpoint_failures`` failed writes in a row the learner stops
(exit status 3), saying where, rather than train on with nothing to resume from.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import json
import logging
import random
import sys
import threading
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import zenoh

from common.config import ConfigError, to_dict
from common.policy import FLAT_OBSERVATION_KEY, Policy, PolicyConfig
from common.ppo.batch import batch_from_segments, episode_statistics
from common.ppo.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint, save_checkpoint
from common.ppo.training_log import TrainingLog
from common.ppo.update import Learner, PpoConfig
from common.ppo.vector_env import EnvFactory
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, WireError
from common.wire.session import WireConfig, declare_publisher, open_session, put
from common.wire.tensors import weights_from_state_dict
from services.learner.intake import MIB, IntakeLimits, SegmentIntake
from services.lifecycle import (
    AlivePeers,
    DEFAULT_ENV_ID,
    EXIT_CONFIG,
    EXIT_FATAL,
    Heartbeats,
    Interrupted,
    PhaseTimer,
    StopSignal,
    check_folder,
    service_main,
)

log = logging.getLogger("planrl.learner")


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """The learner process (DESIGN.md §5)."""

    learner_id: str = "learner"
    env_id: str = DEFAULT_ENV_ID
    """gymnasium id of the actors' env; one instance is made at start to read the spaces."""
    env: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Keyword arguments for the env, as the actors use them."""
    total_steps: int = 10_000_000
    """Env-step budget: the learner stops after learning from this many (paper: 10M)."""
    max_policy_lag: int = 1
    """Segments acted by weights more than this many versions older than the current ones are dropped."""
    run_dir: str = "runs/default"
    """Checkpoints go to <run_dir>/checkpoints, metrics to <run_dir>/progress.csv and TensorBoard."""
    checkpoint_every: int = 1
    """Updates between checkpoints; 1: a crash loses at most the data accepted since the last update."""
    keep_checkpoints: int = 5
    """Newest checkpoints kept (the evaluator copies the best one aside)."""
    seed: int = 2021
    """Seed of the policy init and the minibatch shuffling (Roach: 2021)."""
    device: str = "auto"
    """"auto" (cuda when available), "cpu", "cuda", ..."""
    torch_threads: int = 0
    """CPU threads for the update; 0: torch's default."""
    resume: bool = True
    """Continue from the newest checkpoint in run_dir when there is one."""
    max_checkpoint_failures: int = 3
    """Checkpoint writes failing in a row before the learner stops."""
    intake_max_mib: int = 1024
    """Rollout payloads held undecoded at most [MiB]; beyond it the oldest are dropped and counted."""
    intake_source_mib_per_s: float = 64.0
    """Rollout bytes one source may send per second (4x that as a burst) [MiB/s]; the excess is dropped."""
    policy: PolicyConfig = PolicyConfig()
    ppo: PpoConfig = PpoConfig()
    preset: str = ""
    """Name of the preset these settings came from (common/presets.py; planrl up sets it), recorded in
    checkpoints with env's BEV settings so evaluation rebuilds the same observation."""
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        for name in ("total_steps", "checkpoint_every", "keep_checkpoints", "max_checkpoint_failures",
                     "intake_max_mib", "intake_source_mib_per_s"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.max_policy_lag < 0 or self.torch_threads < 0:
            raise ConfigError("max_policy_lag and torch_threads must not be negative")
        check_folder("run_dir", self.run_dir)

    @property
    def checkpoint_dir(self) -> Path:
        return Path(self.run_dir) / "checkpoints"


def observation_spec(space: gym.Space) -> dict[str, tuple[tuple[int, ...], str]]:
    """{segment observation key: (per-step shape, dtype)} of the env's observation space."""
    if isinstance(space, gym.spaces.Dict):
        return {name: (tuple(sub.shape), np.dtype(sub.dtype).name) for name, sub in space.spaces.items()}
    return {FLAT_OBSERVATION_KEY: (tuple(space.shape), np.dtype(space.dtype).name)}


class LatestWeights:
    """The encoded newest weights, answered to every ``weights/latest`` query."""

    def __init__(self) -> None:
        self._payload: bytes | None = None
        self._lock = threading.Lock()

    def set(self, payload: bytes) -> None:
        with self._lock:
            self._payload = payload

    def answer(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._payload
        if payload is not None:
            query.reply(query.key_expr, payload)


class CheckpointIndex:
    """Announcements of the checkpoints on disk, in ``<checkpoint_dir>/announcements.jsonl``; answers the
    ``checkpoints`` query so an evaluator that (re)starts late still sees every checkpoint kept."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / "announcements.jsonl"
        self._lock = threading.Lock()
        self._announcements: dict[int, CheckpointAnnouncement] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    announcement = CheckpointAnnouncement(**json.loads(line))
                except (json.JSONDecodeError, TypeError, WireError):
                    continue  # a torn last line after a crash
                self._announcements[announcement.step] = announcement

    def add(self, announcement: CheckpointAnnouncement) -> None:
        with self._lock:
            self._announcements[announcement.step] = announcement
            with self.path.open("a") as stream:
                stream.write(json.dumps(dataclasses.asdict(announcement)) + "\n")

    def answer(self, query: zenoh.Query) -> None:
        existing = {str(path) for path in list_checkpoints(self.path.parent)}
        with self._lock:
            kept = [a for a in self._announcements.values() if a.path in existing]
        for announcement in sorted(kept, key=lambda a: a.step):
            query.reply(query.key_expr, encode(announcement))


class CheckpointsFailing(Exception):
    """Checkpoint writes failed max_checkpoint_failures times in a row."""


def run_learner(config: LearnerConfig, stop: StopSignal) -> int:
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    env = EnvFactory(config.env_id, config.env)()
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    policy = Policy.build(config.policy, observation_space, action_space)
    learner = Learner(policy, config.ppo, config.device, seed=config.seed)
    recent_returns: collections.deque[float] = collections.deque(maxlen=100)
    checkpoint = latest_checkpoint(config.checkpoint_dir) if config.resume else None
    if checkpoint is not None:
        try:
            saved = load_checkpoint(checkpoint, learner)
        except ValueError as error:  # other PPO settings or format: a restart would refuse it again
            log.error("cannot resume from %s: %s (or start a new run_dir)", checkpoint, error)
            return EXIT_CONFIG
        recent_returns.extend(float(value) for value in saved.get("recent_returns", []))
        log.info("resumed from %s: version %d, %d env steps", checkpoint, learner.update_count, learner.env_steps)
    try:
        config.checkpoint_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        log.error("cannot make the checkpoint folder %s: %s", config.checkpoint_dir, error.strerror or error)
        return EXIT_FATAL
    limits = IntakeLimits(max_pending_bytes=config.intake_max_mib * MIB,
                          source_bytes_per_s=config.intake_source_mib_per_s * MIB,
                          source_burst_bytes=int(4 * config.intake_source_mib_per_s * MIB))
    intake = SegmentIntake(observation_spec(observation_space), action_space.shape[0], config.max_policy_lag, limits)
    index = CheckpointIndex(config.checkpoint_dir)
    latest = LatestWeights()
    run = config.wire.run
    timer = PhaseTimer()
    saved_version = learner.update_count if checkpoint is not None else -1
    write_failures = 0

    with open_session(config.wire) as session, TrainingLog(config.run_dir) as training_log:
        token = session.liveliness().declare_token(keys.alive(run, "learner", config.learner_id))
        actors = AlivePeers(session, run, "actor")
        subscriber = session.declare_subscriber(
            keys.rollouts(run), lambda sample: intake.offer(keys.instance_of(sample.key_expr), sample.payload.to_bytes())
        )
        weights_publisher = declare_publisher(session, keys.weights(run), "weights")
        weights_queryable = session.declare_queryable(keys.weights_latest(run), latest.answer, complete=True)
        index_queryable = session.declare_queryable(keys.checkpoints_query(run), index.answer, complete=True)
        heartbeats = Heartbeats(session, run, "learner", config.learner_id)

        def publish_weights() -> None:
            payload = encode(weights_from_state_dict(policy.state_dict(), learner.update_count, learner.env_steps))
            latest.set(payload)
            weights_publisher.put(payload)

        def checkpoint_and_announce() -> None:
            """Write and announce a checkpoint; a failed write is logged, and fatal only when it repeats."""
            nonlocal saved_version, write_failures
            extra = {"learner_config": to_dict(config), "recent_returns": list(recent_returns)}
            try:
                path = save_checkpoint(config.checkpoint_dir, learner, extra, keep=config.keep_checkpoints,
                                       preset=config.preset, env=config.env)
                announcement = CheckpointAnnouncement(learner.env_steps, learner.update_count, str(path), time.time())
                index.add(announcement)
            except OSError as error:
                write_failures += 1
                log.error("version %d: %s; the newest good checkpoint is %s (failure %d in a row of %d allowed)",
                          learner.update_count, error, latest_checkpoint(config.checkpoint_dir) or "none",
                          write_failures, config.max_checkpoint_failures)
                if write_failures >= config.max_checkpoint_failures:
                    raise CheckpointsFailing(str(error)) from error
                return
            saved_version, write_failures = learner.update_count, 0
            put(session, keys.checkpoint(run, learner.env_steps), encode(announcement), "announcement")

        phase, learning_steps = "collecting", 0

        def status() -> dict[str, float | int | str]:
            return {
                "phase": phase, "version": learner.update_count, "env_steps": learner.env_steps,
                "total_steps": config.total_steps, "actors": len(actors),
                "pending_steps": intake.pending_steps + learning_steps, "stale_segments": intake.stale_segments,
                "surplus_segments": intake.surplus_segments, "rejected": intake.rejections.total,
                "checkpoint_failures": write_failures, "dropped_payloads": sum(intake.dropped.values()),
                "dropped_mib": intake.dropped_bytes / MIB,
                "episode_return": float(np.mean(recent_returns)) if recent_returns else 0.0,
                **timer.mean_ms(),
            }

        publish_weights()
        exit_status = 0
        log.info("learner up: version %d; waiting for segments on %s", learner.update_count, keys.rollouts(run))
        try:
            if checkpoint is None:
                checkpoint_and_announce()  # version 0: the evaluator's baseline, and a resume point
            while not stop.is_set() and learner.env_steps < config.total_steps:
                with timer.phase("collect"):
                    segments = intake.take(learner.update_count, config.ppo.samples_per_update, timeout=0.5)
                if segments is None:
                    heartbeats.beat(status())
                    continue
                phase, learning_steps = "learning", sum(segment.length for segment in segments)
                # Only a checkpoint on disk survives a stop inside the update: keep the finished state if
                # no checkpoint holds it yet (checkpoint_every > 1, or a failed write).
                version = learner.update_count
                finished = copy.deepcopy(learner.state_dict()) if saved_version != version else None
                try:
                    with heartbeats.in_background(status), stop.interrupting():
                        with timer.phase("batch"):
                            batch = batch_from_segments(segments, config.ppo)
                        with timer.phase("update"):
                            metrics = learner.update(batch)
                except Interrupted:
                    log.info("%s during update %d: that update is dropped (%d env steps); the last finished "
                             "version is %d", stop.reason, version + 1, learning_steps, version)
                    if finished is not None:
                        learner.load_state_dict(finished)
                    break
                phase, learning_steps = "collecting", 0
                for segment in segments:
                    recent_returns.extend(segment.episode_returns.tolist())
                # Checkpoint before publishing: actors then never act with weights a resumed learner lacks.
                if learner.update_count % config.checkpoint_every == 0:
                    with timer.phase("checkpoint"):
                        checkpoint_and_announce()
                with timer.phase("publish"):
                    publish_weights()
                current = status()
                metrics.update(episode_statistics(segments), actors=len(actors), stale_segments=intake.stale_segments,
                               surplus_segments=intake.surplus_segments)
                try:
                    training_log.write(learner.env_steps, metrics)
                except OSError as error:
                    log.error("metrics of version %d not written to %s: %s", learner.update_count,
                              training_log.csv_path, error.strerror or error)
                heartbeats.beat(current, force=True)
                log.info("version %d  env steps %d  return %.2f  actors %d  stale %d  rejected %d  dropped %d  "
                         "update %.1f s", learner.update_count, learner.env_steps, current["episode_return"],
                         len(actors), intake.stale_segments, intake.rejections.total, current["dropped_payloads"],
                         metrics["update_seconds"])
            if saved_version != learner.update_count:
                checkpoint_and_announce()
        except CheckpointsFailing as error:
            log.error("stopping: %d checkpoint writes in a row failed (%s). Free space or fix the permissions "
                      "of %s, then start again: it resumes from %s", config.max_checkpoint_failures, error,
                      config.checkpoint_dir, latest_checkpoint(config.checkpoint_dir) or "the start")
            exit_status = EXIT_FATAL
        finally:
            for declared in (subscriber, weights_queryable, index_queryable, token):
                declared.undeclare()
            actors.undeclare()
    log.info("learner stopped (%s) at version %d, %d env steps; steps kept by actor: %s",
             stop.reason or ("checkpoint writes failing" if exit_status else "budget reached"), learner.update_count,
             learner.env_steps, json.dumps(dict(sorted(intake.steps_by_actor.items()))))
    return exit_status


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl learner", __doc__, LearnerConfig, run_learner, argv)


if __name__ == "__main__":
    sys.exit(main())
