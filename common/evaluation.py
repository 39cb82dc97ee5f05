"""Scoring one policy with its deterministic actions: what the evaluator service runs on each checkpoint.

Two ways, both with the deterministic policy (the Beta mode), ``num_envs`` envs in parallel:

- Episodes (any env, e.g. the toy envs): ``episodes`` episodes, episode k seeded with ``seed + k`` so
  every checkpoint drives the same starts. Records hold return, length and terminal event; the summary
  ``mean_return`` (the score), ``mean_length`` and the fraction of episodes each event ended.
- Route suite (PlanRL/Town-v0 with ``mode="eval"`` and a ``suite``): every route of the suite once, or
  ``repetitions`` times with other traffic seeds (the leaderboard's repetitions), in worker processes that each own an env and the driver (``common.route_workers``), so the scripted
  driver, which needs the env's privileged state, runs there too. Each route's leaderboard
  ``RouteRecord`` comes back as itself (``common.sim.metrics.record_to_dict`` makes it a dict only where
  it is written or sent) and the summary is ``common.sim.metrics.summarize`` (the paper's table columns,
  with ``driving_score`` the score) plus failure categories. A route that cannot be planned is
  a failed record that scores zero; it never stops the suite. With repetitions, each column of the
  summary is the mean over repetitions of that repetition's score, ``<column>/std`` its spread
  (``summarize_repetitions``). ``planrl evaluate`` and the evaluator service both come here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from common.policy import Policy
from common.ppo.segment import EVENTS

if TYPE_CHECKING:
    from common.sim.metrics import RouteRecord


def run_episodes(policy: Policy, envs: gym.vector.VectorEnv, episodes: int, seed: int,
                 sample: bool = False) -> list[dict]:
    """``episodes`` episodes on ``envs`` (autoreset disabled), acting by the distributions' mode or, with
    ``sample``, by sampled actions (torch seeded with ``seed``); one record per episode, by index."""
    if sample:
        torch.manual_seed(seed)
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
        actions = policy.act(observations, deterministic=not sample).action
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
    policy: Policy, make_envs: Callable[[], gym.vector.VectorEnv], suite: str, episodes: int, seed: int,
    sample: bool = False,
) -> tuple[dict[str, float], list[dict]]:
    """(summary metrics, per-episode records) of ``policy``: ``episodes`` seeded episodes on ``make_envs()``."""
    envs = make_envs()
    try:
        records = run_episodes(policy, envs, episodes, seed, sample)
    finally:
        envs.close()
    return summarize(records), records


def evaluate_suite(
    driver: Any, env_id: str, env_kwargs: Mapping[str, Any], num_envs: int, seed: int,
    routes: Sequence[int] | None = None, in_process: bool = False,
    on_record: Callable[[RouteRecord], None] | None = None, sample: bool = False, pool: Any = None,
    repetitions: int = 1, driven: Sequence[RouteRecord] = (),
) -> tuple[dict[str, float], list[RouteRecord]]:
    """(leaderboard summary, per-route records in route order) of ``driver`` on the suite the env kwargs
    name (``mode="eval"``, ``suite``, ``carla_dir``): ``routes`` (default all), ``num_envs`` worker
    processes (or this process with ``in_process``), route r reset with seed ``seed + r`` (other seeds,
    and other traffic, in each further one of ``repetitions``; ``common.route_workers.run_seed``).
    Records come by route, then repetition, each with its ``repetition``.

    ``driver``: a ``common.policy.Policy`` (acting by its distribution's mode, or ``sample``-ing it),
    "scripted" or a DriverSpec.
    ``pool``: a ``common.route_workers.RoutePool`` built with the same env to drive in (its workers then
    stay for the next call) instead of ``num_envs`` new processes.
    ``on_record(record)`` is called as each route finishes (progress displays).
    ``driven``: records of an earlier, interrupted call of the same evaluation; those drives are not made
    again and their records join the summary.
    """
    from common.route_workers import DriverSpec, drive_routes, drive_routes_here

    entries = suite_entries(env_kwargs)
    routes = list(range(len(entries))) if routes is None else list(routes)
    for index in routes:
        if not 0 <= index < len(entries):
            raise ValueError(f"route {index} is outside suite {env_kwargs.get('suite')!r} ({len(entries)} routes, "
                             f"0..{len(entries) - 1})")
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    if repetitions < 1:
        raise ValueError(f"repetitions must be at least 1, got {repetitions}")
    spec = DriverSpec.of(driver, sample)
    kwargs = {**env_kwargs, "mode": "eval"}
    by_run = {(record.route_index, record.repetition): record for record in driven}
    runs = [(index, repetition) for repetition in range(repetitions) for index in routes
            if (index, repetition) not in by_run]
    if pool is not None:
        found = pool.drive(spec, runs, seed)
    elif in_process:
        found = drive_routes_here(spec, env_id, kwargs, runs, seed)
    else:
        found = drive_routes(spec, env_id, kwargs, runs, num_envs, seed)
    for record in found:
        record = suite_record(record, entries)
        by_run[(record.route_index, record.repetition)] = record
        if on_record is not None:
            on_record(record)
    records = [by_run[(index, repetition)] for index in routes for repetition in range(repetitions)]
    return summarize_repetitions(records), records


def suite_record(record: RouteRecord, entries: Sequence) -> RouteRecord:
    """A route worker's record made complete: the suite entry's id and town where the route failed before
    the env knew them."""
    from common.sim.metrics import town_label

    entry = entries[record.route_index]
    return dataclasses.replace(record, route_id=record.route_id or entry.route_id,
                               town=town_label(record.town or str(entry.town)))


def summarize_repetitions(records: list[RouteRecord]) -> dict[str, float]:
    """``summarize_suite`` of each repetition's records (field ``repetition``, 0 where absent), then per
    column the mean over repetitions and, as ``<column>/std``, the sample standard deviation (0 for one
    repetition); failure categories (``ended/``, ``infractions/``) and ``routes``, ``km_driven`` are totals
    over all records. ``repetitions`` says how many there were."""
    groups: dict[int, list[RouteRecord]] = {}
    for record in records:
        groups.setdefault(record.repetition, []).append(record)
    if len(groups) <= 1:
        return {**summarize_suite(records), "repetitions": float(len(groups))}
    each = [summarize_suite(groups[number]) for number in sorted(groups)]
    summary = summarize_suite(records)  # the totals
    for name in each[0]:
        if name.startswith(("ended/", "infractions/")) or name in ("routes", "km_driven"):
            continue
        values = np.array([one[name] for one in each])
        summary[name] = float(values.mean())
        summary[f"{name}/std"] = float(values.std(ddof=1))
    summary["repetitions"] = float(len(each))
    return summary


def suite_entries(env_kwargs: Mapping[str, Any]) -> tuple:
    """The entries of the suite an eval-mode env's kwargs name."""
    from common.sim.suites import load_suite

    carla_dir = env_kwargs.get("carla_dir")
    return load_suite(str(env_kwargs.get("suite", "")), Path(carla_dir) if carla_dir else None).entries


def summarize_suite(records: list[RouteRecord]) -> dict[str, float]:
    """The paper's table columns (``common.sim.metrics.summarize``) and the failure categories: how many
    routes each ending closed (``ended/<ending>``, "failed" for routes that could not be driven) and the
    infractions counted over all routes (``infractions/<kind>``)."""
    from common.sim.metrics import ENDINGS, PENALTY, summarize as summarize_routes

    summary = {name: float(value) for name, value in dataclasses.asdict(summarize_routes(records)).items()}
    for ending in (*ENDINGS, "step_limit", "failed"):
        summary[f"ended/{ending}"] = float(sum(r.ended_by == ending for r in records))
    for kind in (*PENALTY, "blocked", "route_deviations", "timeouts"):
        summary[f"infractions/{kind}"] = float(sum(getattr(r, kind) for r in records))
    return summary
