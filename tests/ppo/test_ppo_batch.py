import dataclasses

import numpy as np
import pytest
import torch

from common.ppo.batch import batch_from_segments, episode_statistics, exploration_tags, minibatches
from common.ppo.gae import gae_reference
from common.ppo.segment import EVENTS, Segment, event_code, event_name
from common.ppo.update import PpoConfig
from common.wire.codec import decode, encode
from common.wire.schema import WireError
from tests.ppo.segment_factory import make_segment


def test_event_codes_round_trip_and_reject_unknown_names():
    assert event_code(None) == 0
    for name in EVENTS:
        assert event_name(event_code(name)) == name
    with pytest.raises(ValueError, match="unknown terminal event"):
        event_code("meteor")
    with pytest.raises(ValueError, match="outside"):
        event_name(len(EVENTS) + 1)


def test_a_segment_of_inconsistent_lengths_is_refused_by_the_wire():
    segment = make_segment(5)
    with pytest.raises(WireError, match=r"log_probs: expected shape \(5,\)"):
        decode(encode(dataclasses.replace(segment, log_probs=segment.log_probs[:4])), Segment)


def test_exploration_tags_cover_the_last_steps_and_stop_at_the_previous_episode():
    events = np.zeros(12, np.int8)
    ends = np.zeros(12, bool)
    ends[2] = True  # an episode without event ends at step 2
    ends[9] = True
    events[9] = event_code("collision")
    tags = exploration_tags(events, ends, steps=5)
    expected = np.zeros(12, np.int8)
    expected[5:10] = event_code("collision")
    np.testing.assert_array_equal(tags, expected)
    # A short episode (steps 3..9) with N_z = 100 is tagged over its own steps only.
    np.testing.assert_array_equal(exploration_tags(events, ends, steps=100)[:10], [0, 0, 0] + [event_code("collision")] * 7)


def test_no_event_means_no_prior_anywhere():
    config = PpoConfig()
    batch = batch_from_segments([make_segment(50, ends=(20,)), make_segment(50, env_index=1)], config)
    assert not batch.prior_mask.any()
    assert torch.all(batch.prior_alpha == 1) and torch.all(batch.prior_beta == 1)


@pytest.mark.parametrize(
    ("event", "dimension", "alpha", "beta"),
    [("collision", 0, 1.0, 2.5), ("red_light", 0, 1.0, 2.5), ("stop_sign", 0, 1.0, 2.5), ("blocked", 0, 2.5, 1.0), ("route_deviation", 1, 1.0, 1.0)],
)
def test_each_event_tags_the_paper_prior_on_its_dimension_only(event, dimension, alpha, beta):
    config = PpoConfig(exploration_steps=10)
    batch = batch_from_segments([make_segment(30, ends=(24,), events={24: event})], config)
    tagged = batch.prior_mask.any(dim=1).numpy()
    np.testing.assert_array_equal(np.flatnonzero(tagged), np.arange(15, 25))
    assert batch.prior_mask[15:25, dimension].all() and not batch.prior_mask[:, 1 - dimension].any()
    assert torch.all(batch.prior_alpha[15:25, dimension] == alpha)
    assert torch.all(batch.prior_beta[15:25, dimension] == beta)


def test_tags_cross_segment_boundaries_of_one_env_in_sequence_order():
    config = PpoConfig(exploration_steps=8)
    # Env 0: an event at step 2 of its second segment tags the last 5 steps of the first one.
    # Segments arrive out of order and interleaved with another env's.
    first = make_segment(10, sequence=4)
    second = make_segment(10, ends=(2,), events={2: "blocked"}, sequence=5)
    other = make_segment(10, env_index=1, sequence=4)
    batch = batch_from_segments([second, other, first], config)
    # Order inside the batch: env 0's chain (seq 4, then 5), then env 1.
    np.testing.assert_array_equal(batch.log_probs[:10].numpy(), first.log_probs)
    tagged = np.flatnonzero(batch.prior_mask[:, 0].numpy())
    np.testing.assert_array_equal(tagged, np.arange(5, 13))


def test_a_sequence_gap_stops_the_tags():
    config = PpoConfig(exploration_steps=8)
    first = make_segment(10, sequence=1)
    after_gap = make_segment(10, ends=(2,), events={2: "blocked"}, sequence=3)
    batch = batch_from_segments([first, after_gap], config)
    np.testing.assert_array_equal(np.flatnonzero(batch.prior_mask[:, 0].numpy()), np.arange(10, 13))


def test_batch_advantages_are_gae_of_each_segment():
    config = PpoConfig()
    segments = [
        make_segment(20, ends=(7,), truncations=(13,), env_index=0),
        make_segment(20, truncations=(3,), env_index=1),
        make_segment(11, ends=(10,), env_index=2),  # another length goes through its own group
    ]
    batch = batch_from_segments(segments, config)
    offset = 0
    for s in segments:
        expected, expected_returns = gae_reference(
            s.rewards, s.values, s.terminated, s.truncated, s.truncation_values, s.bootstrap_value, 0.99, 0.9
        )
        np.testing.assert_allclose(batch.advantages[offset : offset + s.length].numpy(), expected, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(batch.returns[offset : offset + s.length].numpy(), expected_returns, rtol=1e-5, atol=1e-5)
        offset += s.length
    assert batch.observations["obs"].shape == (51, 3)


def test_duplicate_sequence_numbers_are_an_error():
    with pytest.raises(ValueError, match="share sequence"):
        batch_from_segments([make_segment(5), make_segment(5)], PpoConfig())


def test_minibatches_cover_every_sample_once():
    batch = batch_from_segments([make_segment(37, env_index=i) for i in range(3)], PpoConfig())
    seen = torch.cat([mb.log_probs for mb in minibatches(batch, 16, torch.Generator().manual_seed(0))])
    assert len(seen) == 111
    torch.testing.assert_close(torch.sort(seen).values, torch.sort(batch.log_probs).values)
    sizes = [len(mb.log_probs) for mb in minibatches(batch, 16)]
    assert sizes == [16] * 6 + [15]


def test_episode_statistics_summarise_finished_episodes():
    a, b = make_segment(5), make_segment(5, env_index=1)
    a = dataclasses.replace(a, episode_returns=np.array([1.0, 3.0]), episode_lengths=np.array([10, 20]),
                            event_counts={"collision": 1})
    b = dataclasses.replace(b, rewards=np.array([0.0, 1.0, 1.0, 1.0, 2.0], np.float32))
    stats = episode_statistics([a, b])
    assert stats["episodes"] == 2 and stats["episode_return"] == 2.0 and stats["episode_length"] == 15.0
    assert stats["reward_per_step"] == pytest.approx((a.rewards.sum() + 5.0) / 10)
    assert stats["events/collision"] == 1 and stats["events/blocked"] == 0
