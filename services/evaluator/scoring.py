"""Scoring one policy: the seam between the evaluator service and the simulator's evaluation suites.

Today: ``episodes`` episodes of the configured gymnasium env with the deterministic policy (the Beta
mode), episode k seeded with ``seed + k`` so every checkpoint drives the same starts, spread over
``num_envs`` envs stepping in parallel. Per-episode records hold return, length and the terminal event;
the summary holds ``mean_return`` (the score for envs without leaderboard metrics), ``mean_length`` and
the fraction of episodes each event ended. When the PlanRL env's route suites and leaderboard metrics
(common.sim.suites / common.sim.metrics) are present, ``evaluate`` is where they plug in: the records
become per-route leaderboard records and the summary the paper's table columns (driving_score first).
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from common.policy import Policy
from common.ppo.segment import EVENTS


def run_episodes(policy: Policy, envs: gym.vector.VectorEnv, episodes: int, seed: int) -> list[dict]:
    """``episodes`` deterministic episodes on ``envs`` (autoreset disabled); one record per episode, by index."""
    count = envs.num_envs
    next_episode = 0
    running: list[int | None] = [None] * count  # episode index each env is driving, None when idle
    seeds: list[int | None] = []
    for index in range(count):
        running[index] = next_episode if next_episode < episodes else None
        seeds.append(seed + next_episode if next_episode < episodes else None)
        next_episode += 1
    observations, _ = envs.reset(seed=seeds)
    returns = np.zeros(count)
    lengths = np.zeros(count, np.int64)
    records: dict[int, dict] = {}
    while len(records) < episodes:
        actions = policy.act(observations, deterministic=True).action
        observations, rewards, terminated, truncated, infos = envs.step(actions)
        returns += rewards
        lengths += 1
        done = np.logical_or(terminated, truncated)
        if not done.any():
            continue
        events = infos.get("event", [None] * count)
        reset_seeds: list[int | None] = [None] * count
        for index in np.flatnonzero(done):
            episode = running[index]
            if episode is not None:
                event = events[index] if events[index] in EVENTS else None
                records[episode] = {
                    "episode": episode,
                    "seed": seed + episode,
                    "return": float(returns[index]),
                    "length": int(lengths[index]),
                    "event": event or "",
                    "truncated": int(truncated[index]),
                }
            running[index] = next_episode if next_episode < episodes else None
            reset_seeds[index] = seed + next_episode if next_episode < episodes else None
            next_episode += 1
            returns[index], lengths[index] = 0.0, 0
        observations, _ = envs.reset(seed=reset_seeds, options={"reset_mask": done})
    return [records[k] for k in range(episodes)]


def summarize(records: list[dict]) -> dict[str, float]:
    summary = {
        "episodes": float(len(records)),
        "mean_return": float(np.mean([r["return"] for r in records])),
        "mean_length": float(np.mean([r["length"] for r in records])),
    }
    for event in EVENTS:
        summary[f"rate/{event}"] = float(np.mean([r["event"] == event for r in records]))
    return summary


def evaluate(
    policy: Policy, make_envs: Callable[[], gym.vector.VectorEnv], suite: str, episodes: int, seed: int
) -> tuple[dict[str, float], list[dict]]:
    """(summary metrics, per-episode records) of ``policy`` on ``suite`` (today: the env id itself)."""
    envs = make_envs()
    try:
        records = run_episodes(policy, envs, episodes, seed)
    finally:
        envs.close()
    return summarize(records), records
