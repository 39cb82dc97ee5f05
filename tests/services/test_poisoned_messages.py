"""Messages that used to end or poison a run, sent by a zenoh client on the run's router: each is checked
before it touches state. Real learner and actor processes on loopback."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.vector_env import EnvFactory
from common.wire import keys
from common.wire.codec import Rejections, encode
from common.wire.session import declare_publisher
from common.wire.tensors import policy_from_bytes, policy_to_bytes
from services.actor.main import load_weights
from tests.services.conftest import TINY_PPO, TOY_ENV, Watcher, toy_segment, wait_until

RUN = "poison"


def sets(*pairs: str) -> list[str]:
    return [argument for pair in pairs for argument in ("--set", pair)]


def toy_policy() -> Policy:
    probe = EnvFactory(TOY_ENV)()
    policy = Policy.build(PolicyConfig(), probe.observation_space, probe.action_space)
    probe.close()
    return policy


def longer(segment, steps: int):
    """``segment`` repeated to ``steps`` steps."""
    times = -(-steps // segment.length)
    arrays = ("unit_actions", "log_probs", "values", "rewards", "terminated", "truncated", "events",
              "truncation_values")
    return dataclasses.replace(segment, observations={"obs": np.concatenate([segment.observations["obs"]] * times)},
                               **{name: np.concatenate([getattr(segment, name)] * times) for name in arrays})


def test_poisoned_rollouts_are_counted_and_the_learner_goes_on(services, endpoint, tmp_path):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    services.start("router", ["router", "--listen", endpoint])
    learner = services.start("learner", ["learner", *wire, *sets(f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"',
                                                                 *TINY_PPO, "torch_threads=1", "segment_length=32")])
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("learner/learner")  # noqa: E731
    try:
        wait_until(lambda: status().get("version") == 0, 60, "the learner up", services.logs)
        publisher = watcher.publisher(keys.rollout(RUN, "mallory"), "experience")
        valid = toy_segment(actor_id="mallory", steps=32)
        extreme = dataclasses.replace(valid, sequence=1, rewards=np.full(32, 1e30, np.float32))
        huge_return = dataclasses.replace(valid, sequence=2, episode_returns=np.array([1e300]),
                                          episode_lengths=np.array([5]))
        for segment in (longer(valid, 100_000), extreme, huge_return, valid, valid):
            publisher.put(encode(segment))
        wait_until(lambda: status().get("rejected", 0) >= 3 and status().get("duplicate_segments", 0) >= 1, 30,
                   "three rejections and one duplicate", services.logs)
        assert status()["pending_steps"] == 32 and status()["env_steps"] == 0
        for sequence in range(3, 10):  # 7 more: with the one kept, 256 steps, one update
            publisher.put(encode(dataclasses.replace(valid, sequence=sequence)))
        wait_until(lambda: status().get("version", 0) >= 1, 60, "an update", services.logs)
        assert status()["env_steps"] == 256 and learner.poll() is None, services.log("learner")
    finally:
        watcher.close()
    assert "Traceback" not in services.log("learner")


def test_weights_with_one_wrong_tensor_leave_the_policy_as_it_was():
    policy = toy_policy()
    before = {name: tensor.clone() for name, tensor in policy.state_dict().items()}
    arrays = {name: torch.full_like(tensor, 0.5) for name, tensor in policy.state_dict().items()}
    last = list(arrays)[-1]
    arrays[last] = torch.zeros(tuple(size + 1 for size in arrays[last].shape))
    inbox = type("Inbox", (), {"rejections": Rejections(), "version": 3})()
    assert load_weights(policy, policy_from_bytes(policy_to_bytes(arrays, policy.config, version=4)), inbox) is False
    assert inbox.version == 3 and inbox.rejections.total == 1
    for name, tensor in policy.state_dict().items():
        assert torch.equal(tensor, before[name]), f"{name} was overwritten by a rejected message"


def test_an_actor_keeps_its_weights_and_version_when_a_broadcast_does_not_fit(services, endpoint):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    services.start("router", ["router", "--listen", endpoint])
    watcher = Watcher(RUN, endpoint)
    policy = toy_policy()
    good = policy_to_bytes(policy.state_dict(), policy.config, version=0)
    queryable = watcher.session.declare_queryable(keys.weights_latest(RUN), lambda query: query.reply(
        query.key_expr, good), complete=True)
    services.start("actor-0", ["actor", *wire, *sets('actor_id="actor-0"', f'env_id="{TOY_ENV}"', "in_process=true",
                                                    "segment_length=32", "num_envs=1")])
    actor = lambda: watcher.status("actor/actor-0")  # noqa: E731
    try:
        wait_until(lambda: actor().get("segments", 0) >= 1, 60, "the actor acting with version 0", services.logs)
        state = policy.state_dict()
        state[list(state)[-1]] = torch.zeros(3, 3)
        bad = policy_to_bytes(state, policy.config, version=5)
        broadcast = declare_publisher(watcher.session, keys.weights(RUN), "weights")
        wait_until(lambda: broadcast.put(bad) or actor().get("weights_rejected", 0) >= 1, 30, "the rejection",
                   services.logs)
        assert actor()["version"] == 0
        newer = policy_to_bytes(policy.state_dict(), policy.config, version=6)
        wait_until(lambda: broadcast.put(newer) or actor().get("version") == 6, 30, "a good broadcast taken",
                   services.logs)
    finally:
        queryable.undeclare()
        watcher.close()
