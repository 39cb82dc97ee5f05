"""The learner's inbox on real segments from the toy env: fresh ones batched, stale, future, broken and
mis-shaped ones dropped and counted."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.intake import IntakeLimits, SegmentIntake, observation_spec
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import Segment
from common.ppo.vector_env import make_vector_env
from common.wire.codec import encode
from common.wire.schema import Rollout
from tests.services.conftest import TOY_ENV


@pytest.fixture(scope="module")
def toy():
    torch.manual_seed(0)
    envs = make_vector_env(TOY_ENV, 2, asynchronous=False)
    policy = Policy.build(PolicyConfig(), envs.single_observation_space, envs.single_action_space)
    collector = RolloutCollector(envs, policy, segment_length=16, actor_id="a", seed=3)
    segments = [segment for _ in range(3) for segment in collector.collect()]
    spec = observation_spec(envs.single_observation_space)
    envs.close()
    return segments, spec


def payload(segment, **changes) -> bytes:
    return encode(dataclasses.replace(segment, **changes))


def test_batch_waits_for_enough_fresh_steps(toy):
    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    assert intake.take(policy_version=0, samples=48, timeout=0.01) is None
    for segment in segments[:2]:
        intake.offer("actor-a", payload(segment))
    assert intake.take(policy_version=0, samples=48, timeout=0.01) is None
    assert intake.pending_steps == 32
    intake.offer("actor-a", payload(segments[2]))
    batch = intake.take(policy_version=0, samples=48, timeout=0.01)
    assert [s.sequence for s in batch] == [0, 0, 1] and sum(s.length for s in batch) == 48
    assert all(type(s) is Segment for s in batch)  # PPO's own record, built from the wire's Rollout
    assert np.array_equal(batch[0].observations["obs"], segments[0].observations["obs"])
    assert intake.accepted_steps == 48 and intake.steps_by_actor["actor-a"] == 48


def test_stale_and_future_versions_are_dropped_and_counted(toy):
    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    intake.offer("actor-a", payload(segments[0], policy_version=3))  # lag 2: stale
    intake.offer("actor-a", payload(segments[1], policy_version=6))  # from a lost future: dropped
    intake.offer("actor-a", payload(segments[2], policy_version=4))  # lag 1: kept
    assert intake.take(policy_version=5, samples=17, timeout=0.01) is None  # 16 fresh steps kept
    assert intake.stale_segments == 2 and intake.stale_steps == 32 and intake.pending_steps == 16
    assert intake.take(policy_version=5, samples=16, timeout=0.01) is not None
    # A kept segment that goes stale while waiting for the batch to fill is dropped too.
    intake.offer("actor-a", payload(segments[3], policy_version=5))
    assert intake.take(policy_version=5, samples=1000, timeout=0.01) is None
    assert intake.take(policy_version=7, samples=1000, timeout=0.01) is None
    assert intake.stale_segments == 3 and intake.pending_steps == 0


def test_broken_and_misshaped_payloads_are_rejected_per_source(toy):
    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    intake.offer("actor-x", b"\x92\x01")
    intake.offer("actor-y", payload(segments[0], observations={"obs": np.zeros((16, 5), np.float32)}))
    intake.offer("actor-z", payload(segments[0], unit_actions=np.full((16, 3), 0.5, np.float32)))
    older = msgpack.unpackb(payload(segments[0]))
    intake.offer("actor-w", msgpack.packb({**older, "version": Rollout.VERSION - 1}))  # an actor not yet upgraded
    assert intake.take(policy_version=0, samples=1, timeout=0.01) is None
    assert intake.rejections.counts == {"actor-x": 1, "actor-y": 1, "actor-z": 1, "actor-w": 1}


def test_a_slow_learner_keeps_only_the_newest_batch_of_a_flood(toy):
    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    for segment in segments:  # 6 segments of 16 steps, sequences 0, 0, 1, 1, 2, 2
        intake.offer("actor-a", payload(segment))
    batch = intake.take(policy_version=0, samples=32, timeout=0.01)
    assert [s.sequence for s in batch] == [2, 2]  # the newest two; older ones never decoded
    assert intake.surplus_segments == 4 and intake.pending_steps == 0
    assert intake.rejections.total == 0 and intake.stale_segments == 0


def test_arrivals_are_capped_in_bytes_and_per_source_rate(toy):
    segments, spec = toy
    size = len(payload(segments[0]))
    limits = IntakeLimits(max_pending_bytes=10 * size, source_bytes_per_s=1.0, source_burst_bytes=6 * size)
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1, limits=limits)
    for _ in range(8):  # one source's burst allows 6
        intake.offer("flooder", payload(segments[0]))
    assert intake.dropped == {"rate": 2} and intake.dropped_bytes == 2 * size
    for source in ("a", "b", "c", "d", "e"):  # 6 + 5 held would pass the byte cap: the oldest go
        intake.offer(source, payload(segments[0]))
    assert intake.dropped == {"rate": 2, "full": 1}
    intake.offer("huge", b"x" * (11 * size))  # larger than the whole cap: never held
    assert intake.dropped["full"] == 2
    batch = intake.take(policy_version=0, samples=16, timeout=0.01)
    assert batch is not None and intake.received == 14


def test_a_rollout_longer_than_the_segment_length_is_rejected(toy):
    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1, limits=IntakeLimits(max_segment_steps=16))
    long = dataclasses.replace(segments[0], **{name: np.concatenate([getattr(segments[0], name)] * 100) for name in (
        "unit_actions", "log_probs", "values", "rewards", "terminated", "truncated", "events", "truncation_values")},
        observations={"obs": np.concatenate([segments[0].observations["obs"]] * 100)})
    intake.offer("actor-a", payload(long))
    intake.offer("actor-a", payload(segments[1]))
    assert intake.take(policy_version=0, samples=17, timeout=0.01) is None  # the 1600 steps never count
    assert intake.pending_steps == 16 and intake.rejections.counts == {"actor-a": 1}


@pytest.mark.parametrize("field,value", [("rewards", 1e30), ("values", -1e12), ("log_probs", -1e9),
                                         ("truncation_values", 1e9), ("bootstrap_value", 3e38),
                                         ("episode_returns", 1e300)])
def test_numbers_beyond_what_env_and_policy_produce_are_rejected(toy, field, value):
    segments, spec = toy
    segment = segments[0]
    if field == "bootstrap_value":
        changed = dataclasses.replace(segment, bootstrap_value=value)
    elif field == "episode_returns":
        changed = dataclasses.replace(segment, episode_returns=np.array([value]), episode_lengths=np.array([5]))
    else:
        array = getattr(segment, field).copy()
        array[3] = value
        changed = dataclasses.replace(segment, **{field: array})
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    intake.offer("actor-a", payload(changed))
    assert intake.take(policy_version=0, samples=1, timeout=0.01) is None
    assert intake.rejections.counts == {"actor-a": 1}


def test_a_segment_sent_twice_is_dropped_and_counted_never_raised(toy):
    from common.ppo.batch import batch_from_segments
    from common.ppo.update import PpoConfig

    segments, spec = toy
    intake = SegmentIntake(spec, action_dim=2, max_policy_lag=1)
    for segment in (segments[0], segments[0]):  # twice within one batch
        intake.offer("actor-a", payload(segment))
    assert intake.take(policy_version=0, samples=32, timeout=0.01) is None
    assert intake.duplicate_segments == 1 and intake.pending_steps == 16
    intake.offer("actor-a", payload(segments[1]))
    batch = intake.take(policy_version=0, samples=32, timeout=0.01)
    batch_from_segments(batch, PpoConfig(samples_per_update=32, minibatch_size=16))
    intake.offer("actor-a", payload(segments[1]))  # again, after it was taken
    assert intake.take(policy_version=0, samples=1, timeout=0.01) is None and intake.duplicate_segments == 2
