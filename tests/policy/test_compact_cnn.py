"""The compact encoder: its layer table at 96 px, the same heads as Roach's network, clear size errors,
and bf16 + channels_last as accurate as for Roach's CNN."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from common.config import ConfigError, from_dict
from common.policy import Policy, PolicyConfig
from common.policy.compact_cnn import CompactCnn
from common.policy.network import ENCODERS
from common.policy.roach_cnn import RoachCnn

COMPACT_SPACE = gym.spaces.Dict(
    bev=gym.spaces.Box(0, 255, (15, 96, 96), np.uint8),
    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
)
PLAN_ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))


def bev_batch(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    bev = np.zeros((batch, 15, 96, 96), np.uint8)
    for i in range(batch):
        for channel in range(15):
            row, column = rng.integers(0, 80, 2)
            bev[i, channel, row : row + rng.integers(3, 20), column : column + rng.integers(3, 20)] = rng.choice([80, 120, 255])
    return {"bev": bev, "measurements": rng.normal(size=(batch, 6)).astype(np.float32)}


@pytest.fixture(scope="module")
def compact_policy() -> Policy:
    torch.manual_seed(0)
    return Policy.build(PolicyConfig(encoder="compact", bf16_convolutions="off"), COMPACT_SPACE, PLAN_ACTIONS)


def test_compact_network_has_its_layer_table_and_roachs_heads(compact_policy):
    trunk = compact_policy.trunk
    assert isinstance(trunk, CompactCnn) and trunk.flat_size == 128 * 2 * 2 and trunk.output_size == 256
    convolutions = [m for m in trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0], c.padding[0]) for c in convolutions] == [
        (8, 5, 2, 0), (16, 3, 2, 0), (32, 3, 2, 0), (64, 3, 2, 0), (128, 3, 1, 0)]
    assert all(torch.all(c.bias == 0.1) for c in convolutions)
    assert [m.in_features for m in trunk.fusion if isinstance(m, torch.nn.Linear)] == [512 + 256, 512]
    assert compact_policy.alpha_layer.in_features == compact_policy.value_head[0].in_features == 256


def test_roach_encoder_is_the_default_and_old_configs_load_as_roach():
    assert from_dict(PolicyConfig, {"channels_last": True}).encoder == "roach"
    with pytest.raises(ConfigError, match="encoder"):
        from_dict(PolicyConfig, {"encoder": "resnet"})


def test_each_encoder_names_the_smallest_raster_it_takes():
    with pytest.raises(ValueError, match="at least 141 px"):
        Policy.build(PolicyConfig(), COMPACT_SPACE, PLAN_ACTIONS)
    small = gym.spaces.Dict(bev=gym.spaces.Box(0, 255, (15, 64, 64), np.uint8), measurements=COMPACT_SPACE["measurements"])
    with pytest.raises(ValueError, match="CompactCnn.*at least 65 px"):
        Policy.build(PolicyConfig(encoder="compact"), small, PLAN_ACTIONS)


def test_compact_policy_acts_inside_the_bounds(compact_policy):
    out = compact_policy.act(bev_batch(4))
    assert out.action.shape == (4, 2) and np.all(out.action >= PLAN_ACTIONS.low) and np.all(out.action <= PLAN_ACTIONS.high)
    assert np.all(np.isfinite(out.log_prob)) and np.all(np.isfinite(out.value))


@pytest.mark.parametrize("bf16", [False, True])
def test_fast_cpu_settings_keep_the_compact_loss_accurate(compact_policy, bf16):
    observations = bev_batch(16, seed=3)
    unit_actions = torch.rand(16, 2, generator=torch.Generator().manual_seed(0)) * 0.98 + 0.01

    def scored():
        compact_policy.zero_grad()
        result = compact_policy.evaluate(observations, unit_actions)
        (result.log_prob.mean() + result.value.pow(2).mean()).backward()
        return result, torch.cat([p.grad.flatten() for p in compact_policy.parameters()])

    reference, reference_gradient = scored()
    compact_policy.trunk.channels_last = True
    compact_policy.set_bf16_convolutions(bf16)
    try:
        fast, fast_gradient = scored()
    finally:
        compact_policy.trunk.channels_last = False
        compact_policy.set_bf16_convolutions(False)
    assert (fast.log_prob - reference.log_prob).abs().max().item() < 1e-3
    assert (fast.value - reference.value).abs().max().item() < 1e-3
    cosine = torch.nn.functional.cosine_similarity(fast_gradient, reference_gradient, dim=0).item()
    assert cosine > (0.9999 if not bf16 else 0.999)


def test_the_policy_picks_its_encoder_from_the_config_not_by_class(compact_policy):
    assert not isinstance(compact_policy.trunk, RoachCnn)  # siblings: neither must subclass the other
    assert compact_policy.bev_encoder is compact_policy.trunk
    assert ENCODERS == {"roach": RoachCnn, "compact": CompactCnn}
