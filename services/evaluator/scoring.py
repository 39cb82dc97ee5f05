"""Scoring one policy: the seam between the evaluator service and the simulator's evaluation suites.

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


def final_info_fields(infos: dict, index: int) -> dict[str, float | int | str]:
    """The scalar info entries of env ``index`` at its episode's end (and ``infractions.<name>`` counts)."""
    fields: dict[str, float | int | str] = {}
    for key, value in infos.items():
        if key.startswith("_") or key == "event":
            continue
        if key == "infractions" and isinstance(value, dict):
            fields.update({f"infractions.{name}": int(counts[index]) for name, counts in value.items()
                           if not name.startswith("_")})
        elif isinstance(value, np.ndarray) and value.ndim == 1:
            item = value[index]
            if isinstance(item, (str, np.str_)):
                fields[key] = str(item)
            elif isinstance(item, (bool, np.bool_)):
                fields[key] = int(item)
            elif isinstance(item, (int, np.integer, float, np.floating)) and np.isfinite(item):
                fields[key] = item.item() if hasattr(item, "item") else item
    return fields


def route_record(record: dict) -> Any:
    """A leaderboard RouteRecord from one evaluation route's final info (PlanRL/Town-v0 eval mode)."""
    from common.sim.metrics import PENALTY, RouteRecord

    completed = bool(record["terminated"]) and not record["event"]
    completion = 100.0 if completed else 100.0 * min(float(record.get("route_completion", 0.0)), 1.0)
    counts = {
        "collisions_pedestrian": record.get("infractions.collision_pedestrian", 0),
        "collisions_vehicle": record.get("infractions.collision_vehicle", 0),
        "collisions_static": record.get("infractions.collision_static", 0),
        "red_lights": record.get("infractions.red_light", 0),
        "stop_signs": record.get("infractions.stop_sign", 0),
    }
    penalty = float(np.prod([PENALTY[name] ** count for name, count in counts.items()]))
    along = float(record.get("distance_along", 0.0))
    fraction = float(record.get("route_completion", 0.0))
    return RouteRecord(
        route_id=str(record.get("route_id", record["episode"])),
        town=str(record.get("town", "")),
        route_length=along / fraction if fraction > 0 else along,
        route_completion=completion,
        infraction_penalty=penalty,
        driving_score=completion * penalty,
        success=completed and counts["collisions_pedestrian"] + counts["collisions_vehicle"]
        + counts["collisions_static"] == 0,
        **counts,
        blocked=int(record["event"] == "blocked"),
        route_deviations=int(record["event"] == "route_deviation"),
        timeouts=int(record["truncated"]),
        km_driven=along / 1000.0,
        duration=0.1 * record["length"],
    )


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
            records.append({**record, **leaderboard, "route_index": route_index})
    summary = dataclasses.asdict(summarize_routes([route_record(r) for r in records]))
    return {name: float(value) for name, value in summary.items()}, records
