"""``planrl actor``: env processes acting with the newest weights, publishing rollout segments over zenoh.

    planrl actor --connect tcp/127.0.0.1:7447 --set actor_id=actor-1 --set num_envs=4

At start the actor asks the learner's queryable for the latest weights, so it never waits for the next
broadcast; afterwards it takes the newest broadcast weights between segments. While it pauses for newer
weights it asks the queryable again (1 s, doubling to 8 s): the broadcast's one-slot buffer loses a
version when anything else lands in it first, and one lost version must not stall the run. A learner
that (re)joins ends the pause at once: its intake is empty and it needs a share from every actor. Every ``segment_length``
steps each env's Segment (the wire's Rollout) is published on ``planrl/<run>/rollout/<actor_id>``
(BLOCK: experience is never dropped). An env whose simulator dies is restarted with fresh seeds and the
segment in progress is dropped; the actor goes on. It holds the liveliness token ``planrl/<run>/alive/actor/<actor_id>``.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from typing import Any

import torch
import zenoh

from common.policy import Policy
from common.ppo.rollout import RolloutCollector
from common.ppo.vector_env import egos_per_env, make_vector_env
from common.wire import keys
from common.wire.codec import Rejections, encode
from common.wire.schema import Weights, WireError
from common.wire.session import declare_publisher, open_session
from common.wire.tensors import fitting_state_dict, policy_from_bytes
from services.actor.config import ActorConfig
from services.lifecycle import (
    AlivePeers,
    Heartbeats,
    PhaseTimer,
    StopSignal,
    service_main,
)

log = logging.getLogger("planrl.actor")


class WeightsInbox:
    """The newest weights: first by query (the learner's latest), then from the broadcast (RingChannel(1))."""

    def __init__(self, session: zenoh.Session, run: str) -> None:
        self.session, self.run = session, run
        self.version = -1
        self.rejections = Rejections()
        self._broadcast = session.declare_subscriber(keys.weights(run), zenoh.handlers.RingChannel(1))

    def query(self, timeout: float = 2.0) -> Weights | None:
        for reply in self.session.get(keys.weights_latest(self.run), timeout=timeout):
            if reply.ok:
                return self._accept(reply.ok.payload.to_bytes(), "weights query")
        return None

    def poll(self) -> Weights | None:
        sample = self._broadcast.try_recv()
        return self._accept(sample.payload.to_bytes(), "weights broadcast") if sample is not None else None

    def _accept(self, payload: bytes, source: str) -> Weights | None:
        try:
            weights = policy_from_bytes(payload)
        except WireError as error:
            self.rejections.record(source, error)
            return None
        # Any other version is news: newer from a running learner, or older from one that resumed from
        # its last checkpoint after a crash (whose segments would otherwise all look "from the future").
        return weights if weights.version != self.version else None


def load_weights(policy: Policy, weights: Weights, inbox: WeightsInbox) -> bool:
    """Swap the weights in when every tensor fits (checked whole first); otherwise count the message as
    rejected and keep acting with the weights and version of before."""
    try:
        state = fitting_state_dict(weights, policy.state_dict())
    except ValueError as error:
        inbox.rejections.record("weights", error)
        return False
    previous = {name: tensor.clone() for name, tensor in policy.state_dict().items()}
    try:
        policy.load_state_dict(state)
    except RuntimeError as error:  # after the check above only a torch fault: go back to the old weights
        policy.load_state_dict(previous)
        inbox.rejections.record("weights", error)
        return False
    inbox.version = weights.version
    return True


QUERY_BACKOFF_S = (1.0, 8.0)
"""First and longest wait between weights queries while the actor pauses for newer weights [s]."""


def wait_for_new_weights(
    inbox: WeightsInbox, learners: AlivePeers, timeout: float, stop: StopSignal, beat: Callable[[], None],
    more_wanted: Callable[[], bool] = lambda: False,
) -> Weights | None:
    """Newer weights (broadcast or queried), or None once ``timeout`` [s] passed, a learner (re)joined,
    ``more_wanted()`` (the share grew: another actor left), or the actor is stopping."""
    started = time.monotonic()
    joins = learners.joins
    wait, next_query = QUERY_BACKOFF_S[0], started + QUERY_BACKOFF_S[0]
    while time.monotonic() - started < timeout and not stop.wait(0.1):
        beat()
        weights = inbox.poll()
        if weights is None and time.monotonic() >= next_query:
            weights = inbox.query()
            wait = min(2 * wait, QUERY_BACKOFF_S[1])
            next_query = time.monotonic() + wait
        if weights is not None:
            return weights
        if learners.joins != joins:
            log.info("a learner (re)joined: collecting a share for it")
            return None
        if more_wanted():
            log.info("fewer actors alive: collecting a larger share")
            return None
    return None


def run_actor(config: ActorConfig, stop: StopSignal) -> int:
    torch.set_num_threads(config.torch_threads)
    run = config.wire.run
    timer = PhaseTimer()
    with open_session(config.wire) as session:
        token = session.liveliness().declare_token(keys.alive(run, "actor", config.actor_id))
        publisher = declare_publisher(session, keys.rollout(run, config.actor_id), "experience")
        heartbeats = Heartbeats(session, run, "actor", config.actor_id)
        inbox = WeightsInbox(session, run)
        learners = AlivePeers(session, run, "learner")
        actors = AlivePeers(session, run, "actor")
        egos = egos_per_env(config.env.id, config.egos_per_env)
        envs = make_vector_env(config.env.id, config.num_envs, config.env.settings, not config.in_process, egos)
        policy = Policy.build(config.policy, envs.single_observation_space, envs.single_action_space)
        policy.eval()
        restarts = published = steps_before_restarts = 0
        try:
            log.info("%s waiting for weights on %s", config.actor_id, keys.weights_latest(run))
            while inbox.version < 0 and not stop.is_set():
                weights = inbox.query() or inbox.poll()
                if weights is not None:
                    load_weights(policy, weights, inbox)
                elif stop.wait(0.25):
                    break
            collector = _collector(config, envs, policy, session, restarts, inbox.version)

            def status(waiting: int) -> dict[str, float | int | str]:
                return {"version": inbox.version, "segments": published, "waiting_for_weights": waiting,
                        "env_steps": steps_before_restarts + collector.env_steps, "env_restarts": restarts,
                        "weights_rejected": inbox.rejections.total, **timer.mean_ms()}

            def share() -> int:
                return version_share(config, len(actors))

            version_steps = 0  # env steps collected with the current weights
            while not stop.is_set() and (config.max_segments == 0 or published < config.max_segments):
                with timer.phase("weights"):
                    weights = inbox.poll()
                    if weights is None and config.steps_per_version > 0 and share() <= version_steps:
                        weights = wait_for_new_weights(inbox, learners, config.version_wait_s, stop,
                                                       lambda: heartbeats.beat(status(waiting=1)),
                                                       lambda: share() > version_steps)
                        if weights is not None or share() <= version_steps:
                            version_steps = 0  # new weights, or waited long enough: collect another share
                    if weights is not None and load_weights(policy, weights, inbox):
                        collector.policy_version = inbox.version
                        version_steps = 0
                if stop.is_set():
                    break
                # Beats go on while a segment of slow envs is collected: planrl up takes a silent actor as hung.
                with timer.phase("collect"), heartbeats.in_background(lambda: status(waiting=0)):
                    try:
                        segments = collector.collect()
                    except Exception as error:  # noqa: BLE001 - a simulator crash must not stop the actor
                        restarts += 1
                        log.warning("%s: env crashed (%s: %s); restart %d, segment dropped",
                                    config.actor_id, type(error).__name__, error, restarts)
                        steps_before_restarts += collector.env_steps
                        envs.close(terminate=True)
                        envs = make_vector_env(config.env.id, config.num_envs, config.env.settings,
                                               not config.in_process, egos)
                        collector = _collector(config, envs, policy, session, restarts, inbox.version)
                        continue
                with timer.phase("publish"):
                    for segment in segments:
                        publisher.put(encode(segment))
                published += 1
                version_steps += sum(segment.length for segment in segments)
                heartbeats.beat(status(waiting=0))
        finally:
            envs.close(terminate=True)
            learners.undeclare()
            actors.undeclare()
            token.undeclare()
    log.info("%s stopped (%s) after %d segments per env, %d env restarts",
             config.actor_id, stop.reason or "done", published, restarts)
    return 0


def version_share(config: ActorConfig, actors_alive: int) -> int:
    """Env steps to collect with one version: this actor's part of the learner's next update, and of the
    ``shares_ahead`` after it."""
    if not config.samples_per_update:
        part = config.steps_per_version
    else:
        part = -(-config.samples_per_update // max(1, actors_alive))
    return part * (1 + config.shares_ahead)


def _collector(
    config: ActorConfig, envs: Any, policy: Policy, session: zenoh.Session, restarts: int, version: int
) -> RolloutCollector:
    # A new incarnation (actor process or env restart) starts new sequence numbers: its segments carry
    # their own id so the batch builder never chains them to the previous incarnation's.
    incarnation = f"{config.actor_id}.{str(session.zid())[:8]}.{restarts}"
    collector = RolloutCollector(envs, policy, config.segment_length, actor_id=incarnation,
                                 seed=config.env_seed + 1000 * restarts, reuse_buffers=True)
    collector.policy_version = max(0, version)
    return collector


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl actor", __doc__, ActorConfig, run_actor, argv)


if __name__ == "__main__":
    sys.exit(main())
