"""Synthetic segments for the PPO tests."""

import numpy as np

from common.ppo.segment import Segment, event_code


def make_segment(length, *, ends=(), events=None, truncations=(), sequence=0, env_index=0, actor_id="a", seed=0):
    """A segment with random rewards/values; ``ends`` terminated steps, ``events`` {step: event name}."""
    rng = np.random.default_rng(seed + 100 * sequence + env_index)
    terminated = np.zeros(length, bool)
    terminated[list(ends)] = True
    truncated = np.zeros(length, bool)
    truncated[list(truncations)] = True
    codes = np.zeros(length, np.int8)
    for step, name in (events or {}).items():
        codes[step] = event_code(name)
    return Segment(
        observations={"obs": rng.normal(size=(length, 3)).astype(np.float32)},
        unit_actions=rng.uniform(0.05, 0.95, (length, 2)).astype(np.float32),
        log_probs=rng.normal(size=length).astype(np.float32),
        values=rng.normal(size=length).astype(np.float32),
        rewards=rng.normal(size=length).astype(np.float32),
        terminated=terminated,
        truncated=truncated,
        events=codes,
        truncation_values=np.where(truncated, rng.normal(size=length), 0.0).astype(np.float32),
        bootstrap_value=float(rng.normal()),
        policy_version=0,
        actor_id=actor_id,
        env_index=env_index,
        sequence=sequence,
    )
