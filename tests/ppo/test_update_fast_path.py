"""The learner's fast path (reused minibatch buffers, channels_last pictures, the 1/255 folded into the first
convolution, fused Adam) gives what the plain path gives: fresh minibatches, the division, foreach Adam."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo import losses
from common.ppo.batch import Minibatcher, batch_from_segments, minibatches
from common.ppo.update import Learner, PpoConfig
from tests.ppo.segment_factory import make_segment

BEV_SHAPE = (15, 72, 72)
SPACE = gym.spaces.Dict(
    bev=gym.spaces.Box(0, 255, BEV_SHAPE, np.uint8),
    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
)
ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))


def picture_segment(length: int, env_index: int, seed: int = 0):
    rng = np.random.default_rng(seed + env_index)
    segment = make_segment(length, env_index=env_index, events={length - 1: "collision"}, ends=(length - 1,))
    bev = np.where(rng.random((length, *BEV_SHAPE)) < 0.05, 255, 0).astype(np.uint8)
    bev[:, 3] = rng.integers(0, 256, (length, *BEV_SHAPE[1:]))
    measurements = rng.normal(size=(length, 6)).astype(np.float32)
    return dataclasses.replace(segment, observations={"bev": bev, "measurements": measurements})


def picture_batch():
    return batch_from_segments([picture_segment(21, env_index=i) for i in range(3)], PpoConfig(exploration_steps=5))


def test_the_batch_keeps_pictures_channels_last_with_their_values():
    segments = [picture_segment(21, env_index=i) for i in range(3)]
    batch = batch_from_segments(segments, PpoConfig())
    bev = batch.observations["bev"]
    assert bev.is_contiguous(memory_format=torch.channels_last) and bev.dtype == torch.uint8
    ordered = sorted(segments, key=lambda s: s.env_index)  # one chain per env, in the order batch_from_segments keeps
    np.testing.assert_array_equal(bev.numpy(), np.concatenate([s.observations["bev"] for s in ordered]))
    assert batch.observations["measurements"].is_contiguous()


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_a_kept_picture_buffer_holds_each_new_batch_exactly(dtype):
    pictures: dict[str, np.ndarray] = {}
    for seed, lengths in ((0, (21, 21, 21)), (7, (9, 30)), (11, (5,))):  # larger, then smaller batches
        segments = [picture_segment(length, env_index=i, seed=seed) for i, length in enumerate(lengths)]
        segments = [dataclasses.replace(s, observations={**s.observations, "bev": s.observations["bev"].astype(dtype)})
                    for s in segments]
        batch = batch_from_segments(segments, PpoConfig(), pictures)
        bev = batch.observations["bev"]
        assert bev.is_contiguous(memory_format=torch.channels_last)
        assert np.shares_memory(bev.numpy(), pictures["bev"])
        fresh = batch_from_segments(segments, PpoConfig())
        np.testing.assert_array_equal(bev.numpy(), fresh.observations["bev"].numpy())
    assert len(pictures["bev"]) == 63  # the largest batch's rows, allocated once


def test_minibatcher_gives_the_plain_minibatches_in_reused_buffers():
    batch = picture_batch()
    minibatcher = Minibatcher(16)
    fast_generator, plain_generator = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    pointers = set()
    for _ in range(2):  # a second pass reuses the buffers of the first
        plain = list(minibatches(batch, 16, plain_generator))
        fast_sizes = []
        for fast, expected in zip(minibatcher.shuffled(batch, fast_generator), plain, strict=True):
            fast_sizes.append(len(fast.log_probs))
            for name in ("unit_actions", "log_probs", "advantages", "returns", "prior_alpha", "prior_mask"):
                torch.testing.assert_close(getattr(fast, name), getattr(expected, name), rtol=0, atol=0)
            for key in ("bev", "measurements"):
                torch.testing.assert_close(fast.observations[key], expected.observations[key], rtol=0, atol=0)
            assert fast.observations["bev"].is_contiguous(memory_format=torch.channels_last)
            pointers.add(fast.observations["bev"].data_ptr())
        assert fast_sizes == [16, 16, 16, 15]
    assert len(pointers) == 1


def test_the_folded_pixel_scale_matches_dividing_the_picture():
    torch.manual_seed(0)
    policy = Policy.build(PolicyConfig(encoder="compact", bf16_convolutions="off", channels_last=False), SPACE, ACTIONS)
    encoder = policy.bev_encoder
    batch = picture_batch()
    bev, measurements = batch.observations["bev"][:8], batch.observations["measurements"][:8]
    with torch.no_grad():
        plain = encoder.fusion(
            torch.cat([encoder.convolutions(bev.float() / 255.0), encoder.measurements(measurements)], dim=1)
        )
        folded = encoder(bev, measurements)
        buffer = torch.empty(bev.shape, dtype=torch.float32)
        from_buffer = encoder(encoder.conv_input(bev, out=buffer), measurements)
    torch.testing.assert_close(folded, plain, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(from_buffer, folded, rtol=0, atol=0)


def plain_update(policy: Policy, batch, config: PpoConfig, generator: torch.Generator) -> None:
    """One PPO update as written before the fast path: fresh minibatches of uint8 pictures, foreach Adam."""
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate, eps=config.adam_eps, foreach=True)
    advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
    batch = batch._replace(advantages=advantages)
    for _ in range(config.epochs):
        for minibatch in minibatches(batch, config.minibatch_size, generator):
            scored = policy.evaluate(minibatch.observations, minibatch.unit_actions)
            total = (
                losses.clipped_surrogate_loss(scored.log_prob, minibatch.log_probs, minibatch.advantages, config.clip_range)
                + config.entropy_coef * losses.entropy_loss(scored.entropy)
                + config.exploration_coef * losses.exploration_loss(
                    scored.alpha, scored.beta, minibatch.prior_alpha, minibatch.prior_beta, minibatch.prior_mask
                )
                + config.value_coef * losses.value_loss(scored.value, minibatch.returns)
            )
            optimizer.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
            optimizer.step()


def test_a_fast_update_moves_the_weights_as_the_plain_one():
    config = PpoConfig(samples_per_update=63, minibatch_size=16, epochs=2, learning_rate=1e-4, target_kl=0.0)
    policy_config = PolicyConfig(encoder="compact", bf16_convolutions="off", channels_last=True)
    torch.manual_seed(0)
    fast = Policy.build(policy_config, SPACE, ACTIONS)
    plain = Policy.build(dataclasses.replace(policy_config, channels_last=False), SPACE, ACTIONS)
    plain.load_state_dict(fast.state_dict())
    start = [p.detach().clone() for p in fast.parameters()]
    batch = picture_batch()
    Learner(fast, config, "cpu", seed=5).update(batch)
    plain_update(plain, batch, config, torch.Generator().manual_seed(5))
    for before, fast_weight, plain_weight in zip(start, fast.parameters(), plain.parameters(), strict=True):
        plain_step, fast_step = (plain_weight - before).detach(), (fast_weight - before).detach()
        assert plain_step.norm() > 0  # every weight moved, so the comparison below means something
        # Adam divides by √v, so rounding shows most where a gradient is near 0: compare whole steps.
        assert ((fast_step - plain_step).norm() / plain_step.norm()).item() < 1e-3


@pytest.mark.parametrize("native", [True, False])
def test_the_learner_chooses_bf16_for_its_device_where_the_policy_leaves_it_to_auto(native, monkeypatch):
    automatic = Policy.build(PolicyConfig(encoder="compact"), SPACE, ACTIONS)  # settled for this CPU
    chosen = Policy.build(PolicyConfig(encoder="compact", bf16_convolutions="off"), SPACE, ACTIONS)
    monkeypatch.setattr("common.policy.network.has_native_bf16", lambda device: native)  # the learner's device
    assert Learner(automatic, PpoConfig(), "cpu").policy.bev_encoder.bf16_convolutions is native
    assert Learner(chosen, PpoConfig(), "cpu").policy.bev_encoder.bf16_convolutions is False
