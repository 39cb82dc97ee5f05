"""A policy that stands still by its mode (tests of blocked routes): the untrained one no longer does.

The untrained policy's mode asks for about 0.15 m/s², which the tracker's old dead zone at rest turned
into standing; it now drives off. This one's acceleration Beta is (1.2, 3): the mode brakes at about
-2.6 m/s², while sampled actions still move now and then.
"""

from __future__ import annotations

import math

import gymnasium as gym
import torch

from common.policy import Policy, PolicyConfig
from common.policy.beta import CONCENTRATION_MIN


def standing_policy(observation_space: gym.Space, action_space: gym.Space) -> Policy:
    policy = Policy.build(PolicyConfig(), observation_space, action_space).eval()
    with torch.no_grad():
        for layer, concentration in ((policy.alpha_layer, 1.2), (policy.beta_layer, 3.0)):
            layer.weight[0].zero_()
            layer.bias[0] = math.log(math.expm1(concentration - CONCENTRATION_MIN))  # softplus⁻¹
    return policy
