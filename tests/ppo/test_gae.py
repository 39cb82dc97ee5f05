import numpy as np
import pytest

from common.ppo.gae import gae, gae_reference


def test_constant_values_and_one_terminal_reward_by_hand():
    # V ≡ 1, reward 1 only on the terminating last step, γ = 0.5, λ = 1.
    rewards = np.array([0.0, 0.0, 1.0])
    values = np.ones(3)
    terminated = np.array([False, False, True])
    advantages, returns = gae(rewards, values, terminated, np.zeros(3, bool), np.zeros(3), 5.0, 0.5, 1.0)
    # δ = [0 + 0.5·1 − 1, 0 + 0.5·1 − 1, 1 + 0 − 1] = [−0.5, −0.5, 0]; A_t = δ_t + 0.5 A_{t+1}
    np.testing.assert_allclose(advantages, [-0.75, -0.5, 0.0])
    np.testing.assert_allclose(returns, [0.25, 0.5, 1.0])


def test_truncation_bootstraps_from_the_final_observation_value():
    rewards = np.array([1.0, 1.0])
    values = np.array([0.0, 0.0])
    truncated = np.array([True, False])
    advantages, _ = gae(rewards, values, np.zeros(2, bool), truncated, np.array([10.0, 0.0]), 2.0, 0.9, 0.5)
    # Step 0: truncated → δ = 1 + 0.9·10, no recursion into step 1 (another episode).
    # Step 1: δ = 1 + 0.9·bootstrap 2.
    np.testing.assert_allclose(advantages, [10.0, 2.8], rtol=1e-6)
    terminated_advantages, _ = gae(rewards, values, truncated, np.zeros(2, bool), np.array([10.0, 0.0]), 2.0, 0.9, 0.5)
    np.testing.assert_allclose(terminated_advantages, [1.0, 2.8], rtol=1e-6)


def random_episodes(rng, length, envs):
    ends = rng.random((length, envs)) < 0.15
    kind = rng.random((length, envs)) < 0.5
    return (
        rng.normal(size=(length, envs)),
        rng.normal(size=(length, envs)),
        ends & kind,
        ends & ~kind,
        np.where(ends & ~kind, rng.normal(size=(length, envs)), 0.0),
        rng.normal(size=envs),
    )


@pytest.mark.parametrize("seed", range(5))
def test_vectorised_gae_equals_the_plain_loop(seed):
    rng = np.random.default_rng(seed)
    rewards, values, terminated, truncated, truncation_values, bootstrap = random_episodes(rng, 64, 7)
    advantages, returns = gae(rewards, values, terminated, truncated, truncation_values, bootstrap, 0.99, 0.9)
    for env in range(7):
        expected_advantages, expected_returns = gae_reference(
            rewards[:, env], values[:, env], terminated[:, env], truncated[:, env], truncation_values[:, env], bootstrap[env], 0.99, 0.9
        )
        np.testing.assert_allclose(advantages[:, env], expected_advantages, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(returns[:, env], expected_returns, rtol=1e-5, atol=1e-5)


def test_lambda_one_gives_discounted_returns_minus_values():
    rng = np.random.default_rng(3)
    rewards, values = rng.normal(size=6), rng.normal(size=6)
    _, returns = gae(rewards, values, np.zeros(6, bool), np.zeros(6, bool), np.zeros(6), 0.7, 0.9, 1.0)
    discounted = [sum(0.9**k * r for k, r in enumerate(rewards[t:])) + 0.9 ** (6 - t) * 0.7 for t in range(6)]
    np.testing.assert_allclose(returns, discounted, rtol=1e-5)


def test_mismatched_shapes_are_rejected():
    with pytest.raises(ValueError, match="share one shape"):
        gae(np.zeros(3), np.zeros(4), np.zeros(3, bool), np.zeros(3, bool), np.zeros(3), 0.0, 0.99, 0.9)
