"""Generalised advantage estimation (Schulman et al. 2016; paper §III-B: γ = 0.99, λ = 0.9).

For step t with next-state value V', where V' is
- 0 after a terminated step (the episode really ended),
- the value of the final observation after a truncated step (a time limit cut it: bootstrap),
- V(s_{t+1}) otherwise (``bootstrap_value`` after the last step),

    δ_t = r_t + γ V' − V(s_t)
    A_t = δ_t + γ λ A_{t+1}   (the recursion stops at any episode end, terminated or truncated)
    R_t = A_t + V(s_t)        (the value target)

``gae`` runs over many envs at once (time along axis 0, one loop over T); ``gae_reference`` is the plain
per-step loop it must equal, kept for the tests.
"""

from __future__ import annotations

import numpy as np


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    truncation_values: np.ndarray,
    bootstrap_values: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(advantages, returns), each shaped like ``rewards``: (T,) or (T, N) for N envs side by side.

    ``bootstrap_values`` is a scalar for (T,) inputs or (N,) for (T, N) inputs.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)
    shapes = {a.shape for a in (rewards, values, terminated, truncated, np.asarray(truncation_values))}
    if len(shapes) != 1:
        raise ValueError(f"gae inputs must share one shape, got {sorted(shapes)}")
    next_values = np.empty_like(values)
    next_values[:-1] = values[1:]
    next_values[-1] = bootstrap_values
    next_values = np.where(truncated, truncation_values, next_values)
    next_values = np.where(terminated, 0.0, next_values)
    deltas = rewards + gamma * next_values - values
    continues = gamma * gae_lambda * ~(terminated | truncated)
    advantages = np.empty_like(deltas)
    running = np.zeros_like(deltas[0])
    for t in range(len(deltas) - 1, -1, -1):
        running = deltas[t] + continues[t] * running
        advantages[t] = running
    return advantages.astype(np.float32), (advantages + values).astype(np.float32)


def gae_reference(
    rewards, values, terminated, truncated, truncation_values, bootstrap_value, gamma, gae_lambda
) -> tuple[list[float], list[float]]:
    """One env, one step at a time, straight from the definition (slow; for tests)."""
    length = len(rewards)
    advantages = [0.0] * length
    next_advantage = 0.0
    for t in reversed(range(length)):
        if terminated[t]:
            next_value, next_advantage = 0.0, 0.0
        elif truncated[t]:
            next_value, next_advantage = float(truncation_values[t]), 0.0
        elif t == length - 1:
            next_value = float(bootstrap_value)
        else:
            next_value = float(values[t + 1])
        delta = float(rewards[t]) + gamma * next_value - float(values[t])
        advantages[t] = delta + gamma * gae_lambda * next_advantage
        next_advantage = advantages[t]
    returns = [a + float(v) for a, v in zip(advantages, values)]
    return advantages, returns
