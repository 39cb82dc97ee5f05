"""The seam between the env and a simulator: what ``PlanRLEnv`` and ``TownVectorEnv`` need of a world.

SUMO's ``common.sim.sumo.world.World`` is the one implementation shipped; ``sumo_world`` builds it, loading
libsumo only when called, so importing the env, its reward, BEV and rules loads no simulator package.
A world only reports state: it hands back ``Snapshot``s (``common.sim.state``, simulator-free) and a
``RoadMap``. Everything else is the env's: the rules, which the referee (``common.sim.referee``) applies
to those snapshots and a drivable area rasterised from the road map, and the rewards, BEV, planner,
PID and episode ends.

A CARLA-server backend would be a class with these members: ``reset_egos`` loads the town, spawns the
egos on their routes and the traffic, and returns one Snapshot per ego, built from the server's actors
(boxes, progress along the route, lights and stop signs with their ``StopLine``s as
``common.sim.state`` describes them, a stop sign as "stop"); ``road_map`` gives the town's drivable
polygons and lane lines; ``step_egos`` applies one ``VehicleControl`` per ego and ticks the server in
synchronous mode at 10 Hz. The referee then judges it exactly as it judges SUMO (events the server
detects itself, e.g. from a collision sensor, may go into ``Snapshot.events``: the referee adds its own).
The env is given it with ``PlanRLEnv(config, backend=...)`` or ``TownVectorEnv(..., backend=...)``. The
tests' in-memory world (``tests/sim/fake_world.py``) is another implementation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from common.sim.state import RoadMap, Route, Snapshot
from common.sim.sumo.world_config import WorldConfig
from common.vehicle import VehicleControl

RouteWish = Route | np.ndarray | None
"""How an ego's route is given: None for a random long route, a Route, or waypoints to route through."""


class EgoView(Protocol):
    """One ego of a running town, as an env driving it reads it between steps."""

    @property
    def road_map(self) -> RoadMap | None:
        """The town's static geometry (None before the first reset)."""

    @property
    def route(self) -> Route | None:
        """The ego's route; a new object when an endless route was extended."""

    @property
    def distance_driven(self) -> float:
        """Metres the ego has driven this episode."""


class WorldBackend(EgoView, Protocol):
    """A simulated town with one or more egos; ``EgoView``'s members read its first ego."""

    def reset(self, town: str | Path, seed: int, vehicles: int = 0, pedestrians: int = 0,
              route: RouteWish = None) -> Snapshot:
        """Start ``town`` afresh with one ego on ``route``; its first snapshot."""

    def reset_egos(self, town: str | Path, seed: int, vehicles: int = 0, pedestrians: int = 0,
                   routes: list[RouteWish] | tuple[RouteWish, ...] = (None,)) -> list[Snapshot]:
        """Start ``town`` afresh with one ego per route; their first snapshots, in order."""

    def step(self, control: VehicleControl) -> Snapshot:
        """Advance one step (0.1 s) with the one ego driven by ``control``."""

    def step_egos(self, controls: list[VehicleControl]) -> list[Snapshot]:
        """Advance one step with ego k driven by ``controls[k]``; their snapshots, in order."""

    def replace_ego(self, index: int) -> Snapshot:
        """A new episode for ego ``index`` on a new random route, the town going on; its first snapshot."""

    def ego(self, index: int) -> EgoView:
        """Ego ``index``, the same object across resets."""

    def close(self) -> None:
        """Stop the simulation; a later reset starts it again."""


def sumo_world(config: WorldConfig) -> WorldBackend:
    """SUMO's world (``common.sim.sumo.world``), imported only here so the env's modules stay simulator-free."""
    from common.sim.sumo.world import World

    return World(config)
