import gymnasium as gym
import numpy as np
import pytest
import torch

from common.config import ConfigError
from common.policy import Policy, PolicyConfig
from common.ppo.batch import batch_from_segments
from common.ppo.update import PRESETS, Learner, PpoConfig, explained_variance, resolve_device
from tests.ppo.segment_factory import make_segment

OBSERVATIONS = gym.spaces.Box(-5, 5, (3,), np.float32)
ACTIONS = gym.spaces.Box(-1, 1, (2,), np.float32)


def small_policy(seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    return Policy.build(PolicyConfig(head_hidden=32, mlp_hidden=(32,)), OBSERVATIONS, ACTIONS)


def test_paper_preset_holds_the_paper_and_roach_values():
    paper = PRESETS["paper"]
    assert (paper.samples_per_update, paper.minibatch_size, paper.epochs) == (12288, 256, 20)
    assert (paper.learning_rate, paper.gamma, paper.gae_lambda, paper.clip_range) == (1e-5, 0.99, 0.9, 0.2)
    assert (paper.entropy_coef, paper.exploration_coef, paper.value_coef, paper.max_grad_norm) == (0.01, 0.05, 0.5, 0.5)
    assert (paper.target_kl, paper.lr_halving_stops, paper.exploration_steps) == (0.01, 8, 100)
    assert paper == PpoConfig()
    small = PRESETS["small"]
    # Same learning rate × optimiser steps per collected sample as the paper.
    paper_rate = paper.learning_rate * paper.epochs / paper.minibatch_size
    small_rate = small.learning_rate * small.epochs / small.minibatch_size
    assert small_rate == pytest.approx(paper_rate)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("epochs", 0, "epochs"), ("gamma", 1.5, "gamma"), ("exploration_priors", (("meteor", 0, 1.0, 1.0),), "unknown event")],
)
def test_bad_ppo_settings_are_rejected(field, value, message):
    with pytest.raises(ConfigError, match=message):
        PpoConfig(**{field: value})


def test_device_auto_picks_cuda_only_when_available():
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu").type == "cpu"


def test_kl_early_stop_skips_epochs_and_halves_the_learning_rate():
    config = PpoConfig(epochs=5, minibatch_size=32, learning_rate=1e-3, target_kl=1e-12, lr_halving_stops=2)
    learner = Learner(small_policy(), config, "cpu")
    batch = batch_from_segments([make_segment(64, env_index=i) for i in range(2)], config)
    rates = []
    for _ in range(4):
        metrics = learner.update(batch)
        assert metrics["epochs"] == 1.0 and metrics["kl_early_stop"] == 1.0
        rates.append(metrics["learning_rate"])
    assert rates == [1e-3, 5e-4, 5e-4, 2.5e-4]
    assert learner.optimizer.param_groups[0]["lr"] == 2.5e-4
    assert learner.update_count == 4 and learner.env_steps == 4 * 128


def test_the_learning_rate_is_not_halved_below_its_floor():
    config = PpoConfig(epochs=2, minibatch_size=32, learning_rate=1e-3, min_learning_rate=3e-4, target_kl=1e-12,
                       lr_halving_stops=1)
    learner = Learner(small_policy(), config, "cpu")
    batch = batch_from_segments([make_segment(64)], config)
    rates = [learner.update(batch)["learning_rate"] for _ in range(4)]
    assert rates == [5e-4, 3e-4, 3e-4, 3e-4]
    with pytest.raises(ConfigError, match="min_learning_rate"):
        PpoConfig(learning_rate=1e-4, min_learning_rate=2e-4)


def test_without_early_stop_all_epochs_run():
    config = PpoConfig(epochs=3, minibatch_size=64, target_kl=0.0)
    learner = Learner(small_policy(), config, "cpu")
    metrics = learner.update(batch_from_segments([make_segment(64)], config))
    assert metrics["epochs"] == 3.0 and metrics["learning_rate"] == config.learning_rate


def test_explained_variance():
    returns = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(returns, returns) == 1.0
    assert explained_variance(torch.full((4,), 2.5), returns) == pytest.approx(0.0)
