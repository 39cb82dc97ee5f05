"""Where a PlanRLEnv episode starts: the world it drives and judges, a drawn training town, or a route-suite
entry in evaluation."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from common.sim.backend import WorldBackend, sumo_world
from common.sim.env_config import EnvConfig
from common.sim.lane_search import RouteError
from common.sim.referee import Refereed
from common.sim.sumo.world_config import WorldConfig

if TYPE_CHECKING:
    from common.sim.suites import Suite, SuiteEntry

ROUTE_ATTEMPTS = 5
"""Random routes tried per training reset before the town is declared unusable."""
T = TypeVar("T")


def env_world(config: EnvConfig, backend: WorldBackend | None = None) -> Refereed:
    """The world an env drives, judged by the rules of its mode (``evaluation_rules`` in evaluation) and
    its reward's desired speed: ``backend``, or SUMO's built from ``config.world``."""
    world_config = env_world_config(config)
    world = backend if backend is not None else sumo_world(world_config)
    return Refereed(world, world_config.rules, world_config.ego.geometry, world_config.step_length, config.reward)


def env_world_config(config: EnvConfig) -> WorldConfig:
    """``config.world`` with the rules of the env's mode."""
    if config.mode == "eval":
        return dataclasses.replace(config.world, rules=config.evaluation_rules)
    return config.world


def start_training(config: EnvConfig, rng: np.random.Generator, town: str | None,
                   reset: Callable[[str, int, int, int], T]) -> tuple[str, T]:
    """``reset(town, seed, vehicles, pedestrians)`` with a town (``town``, else drawn from ``config.towns``),
    traffic and a SUMO seed; a seed whose random routes run into a dead end is redrawn. The town's name and
    what ``reset`` returned (a world's first snapshot, or the snapshots of a town of egos)."""
    from common.sim.training_towns import draw_training_town, training_towns  # CARLA's towns need sumolib

    # "carla" in towns: Town01-06 with Roach's traffic (common.sim.training_towns)
    towns = training_towns(config.towns, config.vehicles, config.pedestrians, config.carla_dir)
    for attempt in range(ROUTE_ATTEMPTS):
        name, vehicles, pedestrians = draw_training_town(towns, rng, town)
        try:
            return name, reset(name, int(rng.integers(2**31 - 1)), vehicles, pedestrians)
        except RouteError:
            if attempt == ROUTE_ATTEMPTS - 1:
                raise
    raise AssertionError("unreachable")


def env_suite(config: EnvConfig) -> Suite:
    """The evaluation suite ``config`` names."""
    from common.sim.suites import load_suite  # CARLA suites import their maps through SUMO's tools

    return load_suite(config.suite, Path(config.carla_dir) if config.carla_dir else None)


def suite_entry(suite: Suite, index: int, repetition: int = 0) -> SuiteEntry:
    """Entry ``index`` of ``suite``, with the traffic seed of ``repetition``."""
    entries = suite.entries
    if not 0 <= index < len(entries):
        raise ValueError(f"route_index {index} is outside suite {suite.name!r} ({len(entries)} routes)")
    return entries[index].repetition(repetition)
