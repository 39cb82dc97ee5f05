"""PPO with the Beta policy learns the toy TargetReach task (seeded, bounded, a few seconds)."""

import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.batch import batch_from_segments, episode_statistics
from common.ppo.rollout import RolloutCollector
from common.ppo.update import Learner, PpoConfig
from common.ppo.vector_env import make_vector_env
from tests.toy_envs import TARGET_REACH_ID

TOY_ENV = f"tests.toy_envs:{TARGET_REACH_ID}"
TOY_PPO = PpoConfig(samples_per_update=1024, epochs=10, learning_rate=3e-4)


def evaluate_deterministic(policy: Policy, episodes: int, seed: int) -> float:
    envs = make_vector_env(TOY_ENV, episodes, asynchronous=False)
    observations, _ = envs.reset(seed=seed)
    returns, done = np.zeros(episodes), np.zeros(episodes, bool)
    for _ in range(30):
        observations, rewards, terminated, truncated, _ = envs.step(policy.act(observations, deterministic=True).action)
        returns += np.where(done, 0.0, rewards)
        done |= terminated | truncated
    envs.close()
    assert done.all()
    return float(returns.mean())


@pytest.fixture
def one_thread():
    """Small MLPs run fastest on one thread, and a loaded shared machine is not oversubscribed."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_ppo_learns_target_reach(one_thread):
    seed = 0  # seeds 0-3 all pass with these margins
    torch.manual_seed(seed)
    envs = make_vector_env(TOY_ENV, 4, asynchronous=False)
    policy = Policy.build(PolicyConfig(head_hidden=64), envs.single_observation_space, envs.single_action_space)
    learner = Learner(policy, TOY_PPO, "cpu", seed=seed)
    collector = RolloutCollector(envs, policy, TOY_PPO.samples_per_update // 4, seed=seed)
    before = evaluate_deterministic(policy, 32, seed=1000)
    returns = []
    for _ in range(16):
        segments = collector.collect()
        metrics = learner.update(batch_from_segments(segments, TOY_PPO))
        collector.policy_version = learner.update_count
        returns.append(episode_statistics(segments)["episode_return"])
        for name in ("loss/policy", "loss/value", "entropy", "approx_kl", "clip_fraction", "explained_variance"):
            assert np.isfinite(metrics[name]), name
    envs.close()
    after = evaluate_deterministic(policy, 32, seed=1000)
    # Random-ish start: about −1 per episode; heading straight at the target earns about +10.
    assert returns[0] < 2.0 and before < 3.0
    assert np.mean(returns[-3:]) > 6.0
    assert after > 7.0
    assert metrics["explained_variance"] > 0.5
    assert learner.env_steps == 16 * 1024 and learner.update_count == 16
