"""Which town and how much traffic a training episode gets: procedural towns, or CARLA's six (the paper).

``EnvConfig.towns`` lists towns drawn uniformly per episode. The name ``"carla"`` stands for Town01–06
from the CARLA data folder (``EnvConfig.carla_dir``, else ``$PLANRL_CARLA_DIR``, else ../shared/carla
beside the checkout, the folder evaluation reads), each with Roach's per-town traffic ranges
(``roach_facts.md`` §4: vehicle and walker counts drawn uniformly from [low, high) per reset); other
towns take ``EnvConfig.vehicles`` and ``pedestrians``. The start, goal and extension of the route are the
world's (a random long route on the lane graph, extended as it runs out: Roach's endless task).

Without CARLA data the procedural towns stay the default (``default_training_towns``), and
``training_towns_line`` says which towns a run trains on.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.sim.carla import CARLA_XODR, carla_maps, default_carla_dir

log = logging.getLogger("planrl.env")

CARLA = "carla"
"""The ``EnvConfig.towns`` entry that stands for CARLA's Town01–06."""

PROCEDURAL_TOWNS = ("grid_small", "grid_one_lane", "grid_two_lane", "curvy_grid")
"""The procedural training towns (``common.sim.sumo.towns``), the default without CARLA data."""

ROACH_TRAFFIC: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    "Town01": ((0, 150), (0, 300)), "Town02": ((0, 100), (0, 200)), "Town03": ((0, 120), (0, 120)),
    "Town04": ((0, 160), (0, 160)), "Town05": ((0, 160), (0, 160)), "Town06": ((0, 160), (0, 160)),
}
"""CARLA town → ([low, high) vehicles, [low, high) walkers) Roach draws per training reset."""


@dataclasses.dataclass(frozen=True)
class TrainingTown:
    name: str
    """What the episode reports as its town: a procedural name, a map path, or a CARLA town's map path."""
    label: str
    """Short name for messages: the CARLA town (Town01) or ``name``."""
    vehicles: tuple[int, int]
    pedestrians: tuple[int, int]


def default_training_towns(carla_dir: str | Path | None = None) -> tuple[str, ...]:
    """``("carla",)`` where CARLA's six maps are present (the paper's protocol), else the procedural towns."""
    return (CARLA,) if len(carla_maps(default_carla_dir(carla_dir))) == len(CARLA_XODR) else PROCEDURAL_TOWNS


@functools.lru_cache(maxsize=16)
def training_towns(towns: tuple[str, ...], vehicles: tuple[int, int], pedestrians: tuple[int, int],
                   carla_dir: str = "") -> tuple[TrainingTown, ...]:
    """The towns an episode is drawn from, "carla" expanded; ValueError when its maps are missing."""
    expanded: list[TrainingTown] = []
    for town in towns:
        if town != CARLA:
            expanded.append(TrainingTown(str(town), Path(str(town)).stem, tuple(vehicles), tuple(pedestrians)))
            continue
        folder = default_carla_dir(carla_dir)
        maps = carla_maps(folder)
        missing = sorted(set(CARLA_XODR) - set(maps))
        if missing:
            raise ValueError(f'training towns "carla" need the CARLA maps in {folder / "maps" / "xodr"}, missing '
                             f"{', '.join(missing)}; give EnvConfig.carla_dir or set $PLANRL_CARLA_DIR")
        expanded += [TrainingTown(str(maps[name]), name, *ROACH_TRAFFIC[name]) for name in CARLA_XODR]
    log.info("%s", training_towns_line(expanded))  # once per process and setting (cached)
    return tuple(expanded)


def draw_training_town(towns: Sequence[TrainingTown], rng: np.random.Generator,
                       fixed: str | None = None) -> tuple[str, int, int]:
    """(town, vehicles, pedestrians) of one episode: a town drawn uniformly (or ``fixed``, by name or
    label), then its vehicle and pedestrian counts, uniformly from its ranges (this order of draws keeps
    the episodes of procedural runs what they were)."""
    town = towns[int(rng.integers(len(towns)))]  # drawn even when fixed, as the env always did
    town = town if fixed is None else _named(towns, fixed)
    return town.name, int(rng.integers(*town.vehicles)), int(rng.integers(*town.pedestrians))


def _named(towns: Sequence[TrainingTown], fixed: str) -> TrainingTown:
    for town in towns:
        if fixed in (town.name, town.label):
            return town
    first = towns[0]
    return TrainingTown(fixed, Path(fixed).stem, first.vehicles, first.pedestrians)  # as before: any town asked for


def training_towns_line(towns: Sequence[TrainingTown]) -> str:
    """One line saying which towns a run trains on, with their traffic ranges."""
    parts = [f"{town.label} (vehicles {town.vehicles[0]}-{town.vehicles[1] - 1}, pedestrians "
             f"{town.pedestrians[0]}-{town.pedestrians[1] - 1})" for town in towns]
    return f"training on {len(parts)} town(s), one drawn per episode: {', '.join(parts)}"
