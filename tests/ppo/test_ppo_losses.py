import gymnasium as gym
import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo import losses
from common.ppo.batch import batch_from_segments
from common.ppo.update import PpoConfig
from tests.ppo.segment_factory import make_segment


def test_clipped_surrogate_by_hand():
    old = torch.zeros(4)
    log_prob = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.7]))
    advantages = torch.tensor([1.0, 1.0, -2.0, -1.0])
    # min(r A, clip(r) A): 1.2·1, 0.5·1, 1.1·(−2), 0.8·(−1)
    expected = -np.mean([1.2, 0.5, -2.2, -0.8])
    assert losses.clipped_surrogate_loss(log_prob, old, advantages, 0.2).item() == pytest.approx(expected, rel=1e-6)
    assert losses.clip_fraction(log_prob, old, 0.2).item() == pytest.approx(0.75)
    assert losses.approximate_kl(old, old).item() == 0.0
    assert losses.approximate_kl(log_prob, old).item() > 0.0


def test_value_and_entropy_losses():
    assert losses.value_loss(torch.tensor([1.0, 3.0]), torch.tensor([2.0, 1.0])).item() == pytest.approx(2.5)
    assert losses.entropy_loss(torch.tensor([0.5, -1.5])).item() == pytest.approx(0.5)


def test_exploration_loss_is_zero_and_gradient_free_without_tags():
    alpha = torch.tensor([[0.7, 2.0], [3.0, 1.5]], requires_grad=True)
    beta = torch.tensor([[1.2, 0.4], [2.0, 5.0]], requires_grad=True)
    prior_alpha = torch.tensor([[1.0, 1.0], [2.5, 1.0]])
    prior_beta = torch.tensor([[2.5, 1.0], [1.0, 1.0]])
    none = torch.zeros(2, 2, dtype=torch.bool)
    assert losses.exploration_loss(alpha, beta, prior_alpha, prior_beta, none).item() == 0.0
    mask = torch.tensor([[True, False], [False, False]])
    loss = losses.exploration_loss(alpha, beta, prior_alpha, prior_beta, mask)
    loss.backward()
    assert loss.item() > 0
    assert alpha.grad[0, 0] != 0 and torch.all(alpha.grad.flatten()[1:] == 0) and torch.all(beta.grad.flatten()[1:] == 0)


def test_exploration_loss_pulls_the_policy_towards_the_prior():
    torch.manual_seed(0)
    policy = Policy.build(PolicyConfig(head_hidden=32), gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.Box(-1, 1, (2,), np.float32))
    # Every step lies within N_z of a collision: prior B(1, 2.5) on dimension 0 (mean 1/3.5).
    segment = make_segment(64, ends=(63,), events={63: "collision"})
    batch = batch_from_segments([segment], PpoConfig(exploration_steps=100))
    assert batch.prior_mask[:, 0].all() and not batch.prior_mask[:, 1].any()
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)

    def divergence_and_means():
        scored = policy.evaluate(batch.observations, batch.unit_actions)
        loss = losses.exploration_loss(scored.alpha, scored.beta, batch.prior_alpha, batch.prior_beta, batch.prior_mask)
        return loss, (scored.alpha / (scored.alpha + scored.beta)).mean(0).detach()

    before, means_before = divergence_and_means()
    before.backward()
    # The lateral dimension's own output rows get no gradient: the prior leaves that dimension alone.
    assert torch.all(policy.alpha_layer.weight.grad[1] == 0) and torch.all(policy.beta_layer.weight.grad[1] == 0)
    assert policy.alpha_layer.weight.grad[0].abs().sum() > 0
    for _ in range(150):
        loss, _ = divergence_and_means()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after, means_after = divergence_and_means()
    assert after.item() < 0.1 * before.item()
    assert abs(means_after[0].item() - 1 / 3.5) < 0.05 < abs(means_before[0].item() - 1 / 3.5)
