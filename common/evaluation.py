"""Scoring one policy with its deterministic actions: what the evaluator service runs on each checkpoint.

Two ways, both with the deterministic policy (the Beta mode), ``num_envs`` envs stepping in parallel:

- Episodes (any env, e.g. the toy envs): ``episodes`` episodes, episode k seeded with ``seed + k`` so
  every checkpoint drives the same starts. Records hold return, length and terminal event; the summary
  ``mean_return`` (the score), ``mean_length`` and the fraction of episodes each event ended.
- Route suite (PlanRL/Town-v0 with ``mode="eval"`` and a ``suite``): every route of the suite once,
  route r in an env built with ``route_index=r``. Each route's final info becomes a leaderboard
  ``RouteRecord`` and the summary is ``common.sim.metrics.summarize``: the paper's table columns, with
  ``driving_score`` the score.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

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
                    **final_info_fields(infos, index),
                    "episode": episode,
                    "seed": seed + episode,
                    "return": float(returns[index]),
                    "length": int(lengths[index]),
                    "event": event or "",
                    "terminated": int(terminated[index]),
                    "truncated": int(truncated[index]),
                }
            running[index] = next_episode if next_episode < episodes else None
            reset_seeds[index] = seed + next_episode if next_episode < episodes else None
            next_episode += 1
            returns[index], lengths[index] = 0.0, 0
        observations, _ = envs.reset(seed=reset_seeds, options={"reset_mask": done})
    return [records[k] for k in range(episodes)]


def final_info_fields(infos: dict, index: int, prefix: str = "") -> dict[str, float | int | str]:
    """The scalar info entries of env ``index`` at its episode's end; nested dicts (``infractions``,
    ``route_record``) come flattened as ``<key>.<name>``."""
    fields: dict[str, float | int | str] = {}
    for key, value in infos.items():
        if key.startswith("_") or key == "event":
            continue
        if isinstance(value, dict):
            fields.update(final_info_fields(value, index, f"{prefix}{key}."))
        elif isinstance(value, np.ndarray) and value.ndim == 1:
            item = value[index]
            if isinstance(item, (str, np.str_)):
                fields[prefix + key] = str(item)
            elif isinstance(item, (bool, np.bool_)):
                fields[prefix + key] = int(item)
            elif isinstance(item, (int, np.integer, float, np.floating)) and np.isfinite(item):
                fields[prefix + key] = item.item() if hasattr(item, "item") else item
    return fields


def route_record(record: dict) -> Any:
    """The leaderboard RouteRecord the PlanRL env (eval mode) reported at the end of a route."""
    from common.sim.metrics import RouteRecord

    try:
        values = {field.name: record[f"route_record.{field.name}"] for field in dataclasses.fields(RouteRecord)}
    except KeyError as missing:
        raise ValueError(f"the env reported no route record (missing {missing}); is it a PlanRL env in eval mode?") \
            from None
    return RouteRecord(**{**values, "success": bool(values["success"])})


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
    """(summary metrics, per-episode records) of ``policy``: ``episodes`` seeded episodes on ``make_envs()``."""
    envs = make_envs()
    try:
        records = run_episodes(policy, envs, episodes, seed)
    finally:
        envs.close()
    return summarize(records), records


def evaluate_suite(
    policy: Policy, make_route_envs: Callable[[list[int]], gym.vector.VectorEnv], routes: int, num_envs: int,
    seed: int,
) -> tuple[dict[str, float], list[dict]]:
    """(leaderboard summary, per-route records) over routes 0..routes-1, ``num_envs`` at a time;
    ``make_route_envs(indices)`` builds one env per route index."""
    from common.sim.metrics import summarize as summarize_routes

    records: list[dict] = []
    route_records = []
    for start in range(0, routes, num_envs):
        indices = list(range(start, min(start + num_envs, routes)))
        envs = make_route_envs(indices)
        try:
            wave = run_episodes(policy, envs, len(indices), seed + start)
        finally:
            envs.close()
        for route_index, record in zip(indices, wave):
            leaderboard = dataclasses.asdict(route_record(record))
            leaderboard = {k: int(v) if isinstance(v, bool) else v for k, v in leaderboard.items()}
            episode = {k: v for k, v in record.items() if not k.startswith("route_record.")}
            records.append({**episode, **leaderboard, "route_index": route_index})
            route_records.append(route_record(record))
    summary = dataclasses.asdict(summarize_routes(route_records))
    return {name: float(value) for name, value in summary.items()}, records
