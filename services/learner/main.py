"""``planrl learner``: PPO updates on segments from any actors; weights, checkpoints and announcements out.

    planrl learner --listen tcp/127.0.0.1:7447 --set run_dir=runs/try1 --set ppo.samples_per_update=4096

Loop (common.ppo.training's, the one ``planrl train --local`` runs too): take segments from the intake
(common/ppo/intake.py) until one batch of ``ppo.samples_per_update`` fresh env steps is in (stale ones,
older than ``max_policy_lag`` versions, are dropped and counted), build the batch (GAE, exploration tags),
update, write a checkpoint atomically and announce it (services/learner/checkpoints.py), publish the new
weights (DROP: a frozen actor never stalls the learner) and keep them for the ``weights/latest``
queryable; they go out again while stale segments arrive (their actor missed a broadcast). A restarted
learner resumes from its newest checkpoint (weights, optimiser, counters and the recent episode
returns). Alive actors are tracked by liveliness and reported.

Faults: SIGTERM or Ctrl-C during an update stops it within a minibatch; that update is dropped (its
state was never published) and the newest checkpoint holds the last finished one. A checkpoint that
cannot be written (full disk, read-only folder) is logged with its path and reason, the older ones are
kept and training goes on; after ``max_checkpoint_failures`` failed writes in a row the learner stops
(exit status 3), saying where, rather than train on with nothing to resume from.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from collections.abc import Iterator

import torch
import zenoh

from common.policy import Policy
from common.ppo.intake import MIB, IntakeLimits, SegmentIntake, observation_spec
from common.ppo.segment import Segment
from common.ppo.training import Hooks, NoReadableCheckpoint, ResumeError, Training, seed_everything
from common.ppo.training_log import TrainingLog
from common.ppo.update import Learner
from common.ppo.vector_env import EnvFactory
from common.wire import keys
from common.wire.session import declare_publisher, open_session
from common.wire.tensors import policy_to_bytes
from services.learner.checkpoints import AnnouncedCheckpoints, CheckpointsFailing
from services.learner.config import LearnerConfig
from services.lifecycle import (
    AlivePeers,
    EXIT_CONFIG,
    EXIT_FATAL,
    Heartbeats,
    PhaseTimer,
    StopSignal,
    service_main,
)

log = logging.getLogger("planrl.learner")

REPUBLISH_AFTER_S = 1.0
"""Least time between two sends of the same weights to actors that sent stale segments [s]."""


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


class ServiceHooks(Hooks):
    """The service's duties around each update: phase timings, heartbeats with its status, weights
    published after the checkpoint, metrics to the training log, one log line."""

    def __init__(self, config: LearnerConfig, training: Training, session: zenoh.Session, intake: SegmentIntake,
                 checkpoints: AnnouncedCheckpoints) -> None:
        self.config, self.training, self.intake, self.checkpoints = config, training, intake, checkpoints
        run = config.wire.run
        self.actors = AlivePeers(session, run, "actor")
        self.heartbeats = Heartbeats(session, run, "learner", config.learner_id)
        self.latest = LatestWeights()
        self.publisher = declare_publisher(session, keys.weights(run), "weights")
        self.timer = PhaseTimer()
        self.training_log = TrainingLog(config.run_dir)
        self.learning_steps = 0
        self._published_at = 0.0
        self._stale_at_publish = 0

    def publish_weights(self) -> None:
        learner = self.training.learner
        payload = policy_to_bytes(learner.policy.state_dict(), learner.policy.config, learner.update_count,
                                  learner.env_steps)
        self.latest.set(payload)
        self.publisher.put(payload)
        self._published_at, self._stale_at_publish = time.monotonic(), self.intake.stale_segments

    def status(self) -> dict[str, float | int | str]:
        learner, intake = self.training.learner, self.intake
        return {
            "phase": "learning" if self.learning_steps else "collecting", "version": learner.update_count,
            "env_steps": learner.env_steps, "total_steps": self.config.total_steps, "actors": len(self.actors),
            "pending_steps": intake.pending_steps + self.learning_steps, "stale_segments": intake.stale_segments,
            "surplus_segments": intake.surplus_segments, "rejected": intake.rejections.total,
            "duplicate_segments": intake.duplicate_segments, "nonfinite_updates": self.training.nonfinite_updates,
            "checkpoint_failures": self.checkpoints.write_failures, "dropped_payloads": sum(intake.dropped.values()),
            "dropped_mib": intake.dropped_bytes / MIB, "episode_return": self.training.mean_return or 0.0,
            "reward_per_step": self.training.reward_per_step or 0.0,
            **self.timer.mean_ms(),
        }

    def phase(self, name: str) -> contextlib.AbstractContextManager[None]:
        return self.timer.phase(name)

    def idle(self) -> None:
        # Stale segments mean an actor acts with weights it should have replaced. Weights go out DROP, and
        # an actor that never pauses for weights does not ask for them, so after a lost broadcast it would
        # send stale segments for ever while the learner, with nothing fresh to learn from, sent nothing.
        if (self.intake.stale_segments > self._stale_at_publish
                and time.monotonic() - self._published_at >= REPUBLISH_AFTER_S):
            self.publish_weights()
        self.heartbeats.beat(self.status())

    @contextlib.contextmanager
    def learning(self, segments: list[Segment]) -> Iterator[None]:
        self.learning_steps = sum(segment.length for segment in segments)
        try:
            with self.heartbeats.in_background(self.status):
                yield
        finally:
            self.learning_steps = 0

    def dropped(self, version: int, steps: int, reason: str) -> None:
        log.info("%s during update %d: that update is dropped (%d env steps); the last finished version is %d",
                 reason, version + 1, steps, version)

    def updated(self, segments: list[Segment], metrics: dict[str, float]) -> None:
        learner, intake = self.training.learner, self.intake
        with self.timer.phase("publish"):
            self.publish_weights()
        current = self.status()
        metrics.update(actors=len(self.actors), stale_segments=intake.stale_segments,
                       surplus_segments=intake.surplus_segments)
        try:
            self.training_log.write(learner.env_steps, metrics)
        except OSError as error:
            log.error("metrics of version %d not written to %s: %s", learner.update_count,
                      self.training_log.csv_path, error.strerror or error)
        self.heartbeats.beat(current, force=True)
        log.info("version %d  env steps %d  return %.2f  actors %d  stale %d  rejected %d  duplicates %d  dropped %d  "
                 "update %.1f s", learner.update_count, learner.env_steps, current["episode_return"], len(self.actors),
                 intake.stale_segments, intake.rejections.total, intake.duplicate_segments,
                 current["dropped_payloads"], metrics["update_seconds"])

    def close(self) -> None:
        self.training_log.close()
        self.actors.undeclare()


def run_learner(config: LearnerConfig, stop: StopSignal) -> int:
    seed_everything(config.seed)
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    env = EnvFactory(config.env.id, config.env.settings)()
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    policy = Policy.build(config.policy, observation_space, action_space)
    learner = Learner(policy, config.ppo, config.device, seed=config.seed)
    limits = IntakeLimits(max_pending_bytes=config.intake_max_mib * MIB,
                          source_bytes_per_s=config.intake_source_mib_per_s * MIB,
                          source_burst_bytes=int(4 * config.intake_source_mib_per_s * MIB),
                          max_segment_steps=config.segment_length, max_abs_reward=config.max_abs_reward)
    intake = SegmentIntake(observation_spec(observation_space), action_space.shape[0], config.max_policy_lag, limits)
    checkpoints = AnnouncedCheckpoints(config)
    training = Training(learner, checkpoints, config.total_steps)
    try:
        resumed = training.resume() if config.resume else None
    except NoReadableCheckpoint as error:  # a restart would meet them again
        log.error("%s. Move them out of %s to start over, or start a new run_dir", error, config.checkpoint_dir)
        return EXIT_FATAL
    except ResumeError as error:  # other PPO settings or format: a restart would refuse it again
        log.error("%s (or start a new run_dir)", error)
        return EXIT_CONFIG
    if resumed is not None:
        log.info("resumed from %s: version %d, %d env steps", resumed, learner.update_count, learner.env_steps)
    elif config.init_from:
        try:
            training.start_from(config.init_from)
        except ValueError as error:  # an unreadable file is a CheckpointReadError, a ValueError too
            log.error("cannot start from %s", error)
            return EXIT_CONFIG
        log.info("started from %s: version %d, %d env steps, learning rate %.3g", config.init_from,
                 learner.update_count, learner.env_steps, learner.learning_rate)
    try:
        config.checkpoint_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        log.error("cannot make the checkpoint folder %s: %s", config.checkpoint_dir, error.strerror or error)
        return EXIT_FATAL
    run = config.wire.run
    exit_status = 0

    with open_session(config.wire) as session:
        checkpoints.session = session
        hooks = ServiceHooks(config, training, session, intake, checkpoints)
        token = session.liveliness().declare_token(keys.alive(run, "learner", config.learner_id))
        subscriber = session.declare_subscriber(
            keys.rollouts(run), lambda sample: intake.offer(keys.instance_of(sample.key_expr), sample.payload.to_bytes())
        )
        weights_queryable = session.declare_queryable(keys.weights_latest(run), hooks.latest.answer, complete=True)
        index_queryable = session.declare_queryable(keys.checkpoints_query(run), checkpoints.index.answer, complete=True)
        hooks.publish_weights()
        log.info("learner up: version %d; waiting for segments on %s", learner.update_count, keys.rollouts(run))
        try:
            # save_first: version 0 is the evaluator's baseline, and a resume point.
            training.run(lambda version: intake.take(version, config.ppo.samples_per_update, timeout=0.5), hooks,
                         stop, save_first=True)
        except CheckpointsFailing as error:
            log.error("stopping: %d checkpoint writes in a row failed (%s). Free space or fix the permissions "
                      "of %s, then start again: it resumes from %s", config.max_checkpoint_failures, error,
                      config.checkpoint_dir, checkpoints.newest() or "the start")
            exit_status = EXIT_FATAL
        finally:
            for declared in (subscriber, weights_queryable, index_queryable, token):
                declared.undeclare()
            hooks.close()
    log.info("learner stopped (%s) at version %d, %d env steps; steps kept by actor: %s",
             stop.reason or ("checkpoint writes failing" if exit_status else "budget reached"), learner.update_count,
             learner.env_steps, json.dumps(dict(sorted(intake.steps_by_actor.items()))))
    return exit_status


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl learner", __doc__, LearnerConfig, run_learner, argv)


if __name__ == "__main__":
    sys.exit(main())
