import gymnasium as gym
import numpy as np
import pytest
import torch

from common.config import ConfigError
from common.policy import Policy, PolicyConfig
from common.policy import beta as beta_dist
from common.policy.roach_cnn import RoachCnn

BEV_SPACE = gym.spaces.Dict(
    bev=gym.spaces.Box(0, 255, (15, 192, 192), np.uint8),
    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
)
PLAN_ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))
CONTROL_ACTIONS = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


def sparse_bev_batch(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Mask-like BEVs: a few filled rectangles per channel at the brightness levels the env uses."""
    rng = np.random.default_rng(seed)
    bev = np.zeros((batch, 15, 192, 192), np.uint8)
    for i in range(batch):
        for channel in range(15):
            row, column = rng.integers(0, 170, 2)
            bev[i, channel, row : row + rng.integers(5, 40), column : column + rng.integers(5, 40)] = rng.choice([80, 120, 170, 255])
    return {"bev": bev, "measurements": rng.normal(size=(batch, 6)).astype(np.float32)}


@pytest.fixture(scope="module")
def roach_policy() -> Policy:
    torch.manual_seed(0)
    return Policy.build(PolicyConfig(bf16_convolutions="off"), BEV_SPACE, PLAN_ACTIONS)


def test_roach_network_has_the_layer_table_sizes(roach_policy):
    assert roach_policy.trunk.flat_size == 256 * 2 * 2
    assert sum(p.numel() for p in roach_policy.parameters()) == 1_525_813
    convolutions = [m for m in roach_policy.trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0], c.padding[0]) for c in convolutions] == [
        (8, 5, 2, 0), (16, 5, 2, 0), (32, 5, 2, 0), (64, 3, 2, 0), (128, 3, 2, 0), (256, 3, 1, 0)
    ]


def test_roach_init_xavier_relu_gain_and_bias_point_one(roach_policy):
    for conv in (m for m in roach_policy.trunk.modules() if isinstance(m, torch.nn.Conv2d)):
        fan_in = conv.in_channels * conv.kernel_size[0] * conv.kernel_size[1]
        fan_out = conv.out_channels * conv.kernel_size[0] * conv.kernel_size[1]
        bound = np.sqrt(2.0) * np.sqrt(6.0 / (fan_in + fan_out))
        largest = float(conv.weight.detach().abs().max())
        assert 0.9 * bound < largest <= bound  # uniform over the whole Xavier range, not a narrower init
        assert torch.all(conv.bias.detach() == 0.1)


def test_too_small_bev_is_a_clear_error():
    with pytest.raises(ValueError, match="at least 141 px"):
        RoachCnn((15, 96, 96), 6)


def test_act_gives_actions_inside_the_bounds_and_consistent_log_probs(roach_policy):
    observations = sparse_bev_batch(4)
    out = roach_policy.act(observations)
    assert out.action.shape == out.unit_action.shape == (4, 2)
    assert out.log_prob.shape == out.value.shape == (4,)
    assert np.all(out.action >= PLAN_ACTIONS.low) and np.all(out.action <= PLAN_ACTIONS.high)
    np.testing.assert_allclose(out.action, PLAN_ACTIONS.low + out.unit_action * (PLAN_ACTIONS.high - PLAN_ACTIONS.low), rtol=1e-5, atol=1e-5)
    scored = roach_policy.evaluate(observations, torch.from_numpy(out.unit_action))
    np.testing.assert_allclose(scored.log_prob.detach().numpy(), out.log_prob, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(scored.value.detach().numpy(), out.value, rtol=1e-5, atol=1e-6)
    assert scored.log_prob.requires_grad and scored.entropy.shape == (4,)


def test_deterministic_action_is_the_beta_mode(roach_policy):
    observations = sparse_bev_batch(2, seed=1)
    out = roach_policy.act(observations, deterministic=True)
    with torch.no_grad():
        alpha, beta, _ = roach_policy(observations)
    np.testing.assert_allclose(out.unit_action, beta_dist.mode(alpha, beta).numpy(), rtol=1e-6)
    again = roach_policy.act(observations, deterministic=True)
    np.testing.assert_array_equal(out.action, again.action)


def test_the_same_network_serves_the_control_mode():
    torch.manual_seed(0)
    policy = Policy.build(PolicyConfig(bf16_convolutions="off"), BEV_SPACE, CONTROL_ACTIONS)
    out = policy.act(sparse_bev_batch(3))
    assert np.all(np.abs(out.action) <= 1.0)
    assert sum(p.numel() for p in policy.parameters()) == 1_525_813


def test_weights_are_all_float_tensors_and_exclude_the_bounds(roach_policy):
    state = roach_policy.state_dict()
    assert all(t.dtype == torch.float32 for t in state.values())
    assert not any("action_" in name for name in state)
    other = Policy.build(PolicyConfig(bf16_convolutions="off"), BEV_SPACE, PLAN_ACTIONS)
    other.load_state_dict(state)
    observations = sparse_bev_batch(1)
    np.testing.assert_array_equal(other.act(observations, True).action, roach_policy.act(observations, True).action)


def loss_and_gradient(policy: Policy, observations, unit_actions):
    policy.zero_grad()
    scored = policy.evaluate(observations, unit_actions)
    loss = scored.log_prob.mean() + scored.value.pow(2).mean() + scored.entropy.mean()
    loss.backward()
    return scored, loss.item(), torch.cat([p.grad.flatten() for p in policy.parameters()])


@pytest.mark.parametrize(("channels_last", "bf16"), [(True, False), (True, True), (False, True)])
def test_fast_cpu_settings_keep_the_loss_accurate(roach_policy, channels_last, bf16):
    observations = sparse_bev_batch(16, seed=2)
    unit_actions = torch.rand(16, 2, generator=torch.Generator().manual_seed(0)) * 0.98 + 0.01
    reference, reference_loss, reference_gradient = loss_and_gradient(roach_policy, observations, unit_actions)
    roach_policy.trunk.channels_last = channels_last
    roach_policy.set_bf16_convolutions(bf16)
    try:
        fast, fast_loss, fast_gradient = loss_and_gradient(roach_policy, observations, unit_actions)
    finally:
        roach_policy.trunk.channels_last = False
        roach_policy.set_bf16_convolutions(False)
    # A PPO ratio off by 1e-3 is far inside the 0.2 clip; the gradient keeps its direction.
    assert (fast.log_prob - reference.log_prob).abs().max().item() < 1e-3
    assert (fast.value - reference.value).abs().max().item() < 1e-3
    assert abs(fast_loss - reference_loss) < 1e-3
    cosine = torch.nn.functional.cosine_similarity(fast_gradient, reference_gradient, dim=0).item()
    assert cosine > (0.9999 if not bf16 else 0.999)


def test_flat_box_observations_use_the_mlp_trunk():
    policy = Policy.build(PolicyConfig(head_hidden=32), gym.spaces.Box(-1, 1, (4,), np.float32), CONTROL_ACTIONS)
    out = policy.act(np.zeros((5, 4), np.float32))
    assert out.action.shape == (5, 2)
    assert policy.act({"obs": np.zeros((5, 4), np.float32)}, deterministic=True).action.shape == (5, 2)


@pytest.mark.parametrize(
    ("observation_space", "action_space", "message"),
    [
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(3), "1-D Box"),
        (gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-np.inf, np.inf, (2,)), "finite action bounds"),
        (gym.spaces.Dict(image=gym.spaces.Box(0, 1, (3, 4, 4))), CONTROL_ACTIONS, "bev and measurements"),
        (gym.spaces.Box(0, 1, (3, 4, 4)), CONTROL_ACTIONS, "unsupported observation space"),
    ],
)
def test_bad_spaces_are_rejected_clearly(observation_space, action_space, message):
    with pytest.raises(ValueError, match=message):
        Policy.build(PolicyConfig(), observation_space, action_space)


def test_policy_config_is_validated():
    with pytest.raises(ConfigError, match="head_hidden"):
        PolicyConfig(head_hidden=0)
    with pytest.raises(ConfigError, match="bf16_convolutions"):
        PolicyConfig(bf16_convolutions="yes")
