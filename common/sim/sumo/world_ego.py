"""One ego of a town: its car, its SUMO vehicle, its route and its episode clock.

A ``World`` (``common.sim.sumo.world``) holds one of these per learning ego. Everything here belongs to one
ego's episode: the ego model, the route (extended as it runs out), the route tracker, the walkers it
holds back, and the time and distance since its episode began. What the town shares (SUMO, traffic,
held walkers, the town index) stays with the World, which hands it in. The ego only reports its state:
the rules judge it on the env side (``common.sim.referee``), so its snapshots carry no events and every
stop sign near it reads "stop" (owed) until the referee says otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from common.sim.ego import EgoModel
from common.sim.sumo.perception import read_agents, read_signals, scan_agents, subscribe_agents
from common.sim.routes import LanePiece, extend_route
from common.sim.rules import RouteTracker
from common.sim.state import RoadMap, Route, Snapshot, StepEvents
from common.sim.sumo.ego_vehicle import SumoEgo
from common.sim.sumo.town_index import TownIndex
from common.sim.sumo.walkers import Walker, WalkerYield
from common.vehicle import EgoState, VehicleControl


class WorldEgo:
    """An ego of the running town; ``config`` is the World's ``WorldConfig``, ``vehicle`` its SUMO id."""

    def __init__(self, config, vehicle: str) -> None:
        self.config = config
        self.vehicle = vehicle
        self.route: Route | None = None
        self.road_map: RoadMap | None = None
        self.distance_driven = 0.0
        """Metres the ego has driven this episode."""
        self._model = EgoModel(config.ego)
        self._town: TownIndex | None = None
        self._pieces: list[LanePiece] | None = None
        self._rng: np.random.Generator | None = None
        self._sumo: SumoEgo | None = None
        self._yield: WalkerYield | None = None
        self._walkers: list[Walker] = []
        """Walkers of the SUMO pedestrian network near the ego at the last step (held ones not)."""
        self._steps = 0
        self._route_stale = False
        self._scan_next = False
        """The ego was just moved to a new start: read its surroundings by scan, not subscription."""

    @property
    def time(self) -> float:
        """Simulated seconds since this ego's episode began."""
        return self._steps * self.config.step_length

    @property
    def state(self) -> EgoState:
        return self._model.state

    def close(self) -> None:
        """Nothing to release: the World that holds this ego closes the simulation."""

    # --- episode ---------------------------------------------------------------------------------

    def place(self, town: TownIndex, route: Route, pieces: list[LanePiece] | None,
              rng: np.random.Generator) -> EgoState:
        """Stand the car at the start of ``route`` (``pieces``: its lane pieces if it is a random route that
        grows as it is driven) with its episode clock and distance fresh."""
        self._town, self.road_map = town, town.road_map
        self.route, self._pieces, self._rng = route, pieces, rng
        start, second = route.points[0], route.points[1]
        yaw = math.atan2(second[1] - start[1], second[0] - start[0])
        ego = self._model.reset(float(start[0]), float(start[1]), yaw)
        self._tracker = RouteTracker(route, self.config.rules.progress_window)
        self._steps = 0
        self.distance_driven = 0.0
        self._previous = ego
        return ego

    def add_to_sumo(self, ego: EgoState) -> None:
        """Add the ego's vehicle to a simulation that is starting (before its first step)."""
        self._sumo = SumoEgo(self._town.graph, self.config.ego.geometry, self.vehicle)
        self._sumo.add(self.route, self._town.lane_index, ego, self.config.routes.max_snap_distance)
        self._route_stale = self._scan_next = False

    def started(self, walker_width: float) -> None:
        """The simulation made its first step: subscribe to what is around the ego, make walkers wait for it."""
        subscribe_agents(self.vehicle, self.config.perception_radius)
        self._yield = WalkerYield(self._town.crossings, walker_width, self.config.walkers)

    def move_to(self, route: Route, pieces: list[LanePiece] | None) -> EgoState:
        """A new episode on ``route`` while the town goes on: the walkers it held back walk on, and its
        vehicle is moved to the new start in the coming step."""
        geometry = self.config.ego.geometry
        self._yield.update(self.time, self.state, geometry.length, geometry.width, [])  # nobody near: all resume
        self._yield.reset()
        ego = self.place(self._town, route, pieces, self._rng)
        self._sumo.move(ego)
        self._route_stale = self._scan_next = True
        return ego

    # --- one step --------------------------------------------------------------------------------

    def drive(self, control: VehicleControl) -> EgoState:
        """Integrate ``control`` over one step; SUMO learns of it in ``push``."""
        return self._model.step(control.clipped(), self.config.step_length)

    def push(self, ego: EgoState) -> None:
        """Before SUMO's step: mirror the ego into SUMO, pause the walkers that would walk into it."""
        self._sumo.move(ego)
        geometry = self.config.ego.geometry
        self._yield.update(self.time, ego, geometry.length, geometry.width, self._walkers, self.config.step_length)

    def count(self, ego: EgoState) -> None:
        """After SUMO's step: the episode's clock and distance."""
        self._steps += 1
        self.distance_driven += 0.5 * (ego.speed + self._previous.speed) * self.config.step_length

    @property
    def paused(self) -> frozenset[str]:
        """Walkers this ego holds back."""
        return self._yield.paused if self._yield is not None else frozenset()

    def resumed_while_paused(self, paused_by_others: set[str]) -> list[str]:
        """Walkers this ego let go at its last ``push`` that another ego still holds back."""
        return [person for person in self._yield.resumed if person in paused_by_others]

    # --- what the step produced ------------------------------------------------------------------

    def observe(self, held: dict[str, tuple[float, float]], person_size: tuple[float, float]) -> Snapshot:
        """The snapshot of this ego after the step or the placement; libsumo errors pass up."""
        town, config, ego = self._town, self.config, self.state
        front = self._sumo.front(ego)
        found = scan_agents(front, config.perception_radius) if self._scan_next else None
        self._scan_next = False
        vehicles, pedestrians, self._walkers = read_agents(self.vehicle, town, held, front, config.perception_radius,
                                                           person_size, found)
        progress = self._tracker.update(ego.x, ego.y, ego.yaw)
        signals, _, _ = read_signals(town, self.route, ego, progress.distance_along, config.signal_radius,
                                     config.ego.geometry.length, _owed)
        self._previous = ego
        if self._pieces is not None and self._tracker.arc[-1] - progress.distance_along < config.route_extend_remaining:
            self.route, self._pieces = extend_route(town.graph, self.route, self._pieces, self._rng, config.routes)
            self._tracker.replace(self.route)
            self._route_stale = True
        if self._route_stale:
            self._route_stale = not self._sumo.follow(self.route)
        return Snapshot(self.time, ego, vehicles, pedestrians, signals, StepEvents(), progress)


def _owed(lane: str) -> bool:
    """Every stop sign as owed: whether the ego served it is the referee's to say."""
    return True
