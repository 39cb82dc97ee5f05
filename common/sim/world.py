"""The driving world: a SUMO town with traffic, our ego vehicle, its route and the rules, stepped at 10 Hz.

    world = World(WorldConfig())
    snapshot = world.reset("grid_two_lane", seed=1, vehicles=40, pedestrians=60)
    while not snapshot.events.terminal_event():
        snapshot = world.step(VehicleControl(throttle=0.3))
    world.close()

Each step: the ego model (``common.sim.ego``) integrates the control over 0.1 s; the ego is mirrored into
SUMO (``common.sim.sumo_ego``) so NPCs brake for it and yield to it (the sublane model is on, so a
lane-straddling ego is seen by both lanes, ``../shared/notes/sumo.md`` A3); SUMO advances; the agents
within ``perception_radius`` and the lights and stop signs near the ego are read (``common.sim.perception``);
the rules (``common.sim.rules``) run. What a town holds that no episode changes is built once per town
(``common.sim.town_index``). A reset starts SUMO afresh with the seed, so a seed and the same controls
give the same episode (``loadState`` replays are not reproducible, sumo.md A4).

SUMO's walkers keep to sidewalks, walking areas and crossings; one standing on a car lane (a staged
jaywalker) is placed with ``hold_pedestrian`` and kept there each step (``common.sim.perception`` says
why held walkers are read one by one). Walkers wait for the ego rather than walk into it
(``common.sim.walkers``); NPC junction behaviour is set in a SUMO type file (``common.sim.traffic``).
Traffic is placed before SUMO's first step, so the reset's snapshot already shows it.

libsumo holds one simulation per process and a second start silently replaces the first, so only one
open World per process is allowed. A SUMO failure raises WorldError naming the cause; the world is then
closed and the next reset rebuilds it.
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from pathlib import Path

import libsumo
import numpy as np

from common.sim.ego import EgoModel, EgoModelConfig
from common.sim.perception import read_agents, read_signals, subscribe_agents
from common.sim.road_map import read_net
from common.sim.routes import LaneGraph, LanePiece, RouteError, RoutesConfig, extend_route, plan_route, random_route
from common.sim.rules import RouteTracker, RuleChecker, RulesConfig, StopLine, route_time_limit
from common.sim.state import RoadMap, Route, Snapshot, StepEvents
from common.sim.sumo_ego import EGO, SumoEgo
from common.sim.town_index import TownIndex
from common.sim.towns import Town, TownError, load_town
from common.sim.traffic import Traffic, TrafficConfig, vehicle_type_file
from common.sim.walkers import Walker, WalkerYield, WalkerYieldConfig
from common.vehicle import VehicleControl


class WorldError(RuntimeError):
    """The simulation failed or was misused; the message says what happened and what to do."""


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Settings of the driving world."""

    step_length: float = 0.1
    """Simulated time per step [s] (10 Hz, as Roach and the paper)."""
    perception_radius: float = 50.0
    """Agents within this distance of the ego's front bumper (its SUMO position) are reported [m] (the BEV
    reaches 30.4 m ahead)."""
    signal_radius: float = 50.0
    """Lights and stop signs whose stop line is within this distance are reported [m] (Roach: 50)."""
    lateral_resolution: float | None = 0.8
    """SUMO sublane width [m]; None runs the lane model (faster, but blind to lane-straddling egos)."""
    route_extend_remaining: float = 150.0
    """A random route is extended when less than this much of it is left [m]."""
    rules: RulesConfig = RulesConfig()
    routes: RoutesConfig = RoutesConfig()
    traffic: TrafficConfig = TrafficConfig()
    walkers: WalkerYieldConfig = WalkerYieldConfig()
    ego: EgoModelConfig = EgoModelConfig()
    cache_dir: str | None = None
    """Where built towns are kept; None: ``$PLANRL_TOWN_CACHE`` or ``~/.cache/planrl/towns``."""

    def __post_init__(self) -> None:
        if not 0.01 <= self.step_length <= 1.0:
            raise ValueError(f"step_length must be in [0.01, 1] s, got {self.step_length}")
        if self.perception_radius <= 0 or self.signal_radius <= 0:
            raise ValueError("perception_radius and signal_radius must be positive")
        if self.lateral_resolution is not None and not 0.1 <= self.lateral_resolution <= 2.0:
            raise ValueError(f"lateral_resolution must be in [0.1, 2] m or None, got {self.lateral_resolution}")
        if self.route_extend_remaining <= 0:
            raise ValueError("route_extend_remaining must be positive")


_active: weakref.ref[World] | None = None
"""The World holding this process's libsumo simulation; weak, so a World dropped unclosed frees it."""


class World:
    """One SUMO simulation with an ego; see the module docstring."""

    def __init__(self, config: WorldConfig = WorldConfig()) -> None:
        self.config = config
        self.road_map: RoadMap | None = None
        self.route: Route | None = None
        self.distance_driven = 0.0
        """Metres the ego has driven this episode."""
        self._towns: dict[str, TownIndex] = {}
        self._data: TownIndex | None = None
        self._running = False
        self._ego = EgoModel(config.ego)
        self._person_size = (0.0, 0.0)
        self._held: dict[str, tuple[float, float]] = {}
        self._walkers: list[Walker] = []
        """Walkers of the SUMO pedestrian network near the ego at the last step (held ones not)."""

    # --- episode ---------------------------------------------------------------------------------

    def reset(
        self,
        town: str | Path,
        seed: int,
        vehicles: int = 0,
        pedestrians: int = 0,
        route: Route | np.ndarray | None = None,
    ) -> Snapshot:
        """Start an episode in ``town`` (a shipped name, a .xodr or a .net.xml).

        ``route``: None for a random long route that is extended as it runs out; a Route to drive as
        given; or (N, 2) x, y / (N, 3) x, y, heading waypoints to route through with A*.
        """
        global _active
        holder = _active() if _active is not None else None
        if holder is not None and holder is not self and holder._running:
            raise WorldError(
                "another World in this process holds the libsumo simulation; libsumo runs one simulation "
                "per process (close the other World, or run worlds in separate processes)"
            )
        self._shutdown()
        data = self._town(town)
        self._data, self.road_map = data, data.road_map
        rng = np.random.default_rng(seed)
        self._pieces: list[LanePiece] | None = None
        if route is None:
            self.route, self._pieces = random_route(data.graph, rng, self.config.routes)
        elif isinstance(route, Route):
            self.route = route
        else:
            self.route, _ = plan_route(data.graph, route, self.config.routes)
        if len(self.route.points) < 2:
            raise RouteError("the route has fewer than two points")
        self._rng = rng
        self._held = {}
        start, second = self.route.points[0], self.route.points[1]
        yaw = math.atan2(second[1] - start[1], second[0] - start[0])
        ego = self._ego.reset(float(start[0]), float(start[1]), yaw)
        self._sumo_ego = SumoEgo(data.graph, self.config.ego.geometry)
        self._traffic = Traffic(
            {lane: (data.graph.shapes[lane], data.graph.lengths[lane]) for lane in data.graph.lanes},
            data.sidewalks, rng, self.config.traffic,
        )
        if vehicles < 0 or pedestrians < 0:
            raise ValueError(f"traffic counts must be non-negative, got {vehicles} vehicles, {pedestrians} pedestrians")
        self._guard(lambda: self._start_sumo(seed, ego, vehicles, pedestrians), "starting SUMO with its traffic")
        _active = weakref.ref(self)
        self._walker_yield = WalkerYield(data.crossings, self._person_size[1], self.config.walkers)
        geometry = self.config.ego.geometry
        self._rules = RuleChecker(self.config.rules, data.drivable, geometry.length, geometry.width)
        self._tracker = RouteTracker(self.route, self.config.rules.progress_window)
        self._time_limit = route_time_limit(self.config.rules, self.route.length)
        self._steps = 0
        self.distance_driven = self._last_driven = 0.0
        self._previous = ego
        return self._observe(ego, first=True)

    def step(self, control: VehicleControl) -> Snapshot:
        """Advance 0.1 s with the ego driven by ``control``."""
        if not self._running:
            raise WorldError("step() before reset(), or after close() or a SUMO failure: call reset() first")
        ego = self._ego.step(control.clipped(), self.config.step_length)
        self._guard(lambda: self._advance(ego), "stepping the simulation")
        self._steps += 1
        self._last_driven = 0.5 * (ego.speed + self._previous.speed) * self.config.step_length
        self.distance_driven += self._last_driven
        return self._observe(ego)

    def hold_pedestrian(self, person: str, x: float, y: float) -> None:
        """Stand pedestrian ``person`` at (x, y), a car lane included, from now until the episode ends or
        this is called again (to move it); a person not in the simulation is added (type
        ``traffic.pedestrian_type``). The snapshot reports it wherever it stands."""
        if not self._running:
            raise WorldError("hold_pedestrian() before reset(), or after close() or a SUMO failure: call reset() first")

        def place() -> None:
            try:
                libsumo.person.getTypeID(person)
            except libsumo.TraCIException:  # not in the simulation
                sidewalk = next(iter(self._data.sidewalks))  # any: the walker is moved off it at once
                libsumo.person.add(person, sidewalk.rsplit("_", 1)[0], 0.0, typeID=self.config.traffic.pedestrian_type)
            libsumo.person.moveToXY(person, "", x, y, keepRoute=2)

        self._guard(place, f"placing pedestrian {person}")
        self._held[person] = (float(x), float(y))

    def close(self) -> None:
        """End the simulation; the World can be reset again afterwards."""
        self._shutdown()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def time(self) -> float:
        return self._steps * self.config.step_length

    @property
    def town(self) -> Town | None:
        return self._data.town if self._data else None

    @property
    def lane_graph(self) -> LaneGraph:
        """The current town's lane graph (to plan routes for ``reset``)."""
        if self._data is None:
            raise WorldError("no town loaded yet: call reset() first")
        return self._data.graph

    def stop_lines(self) -> dict[str, list[tuple[str, StopLine]]]:
        """The current town's stop lines: "light" → (TLS id, line) pairs, "stop_sign" → ("", line)."""
        if self._data is None:
            raise WorldError("no town loaded yet: call reset() first")
        return {
            "light": [(light.tls, light.stop) for light in self._data.lights],
            "stop_sign": [("", stop) for stop in self._data.stops],
        }

    # --- SUMO ------------------------------------------------------------------------------------

    def _start_sumo(self, seed: int, ego, vehicles: int, pedestrians: int) -> None:
        args = [
            "sumo", "-n", str(self._data.town.net_path), "--step-length", str(self.config.step_length),
            "--seed", str(seed), "--no-step-log", "true", "--no-warnings", "true", "--collision.action", "none",
            # SUMO's own teleport would take the ego too (it stands on a one-edge route): stuck NPCs are
            # taken out by Traffic.remove_stuck instead, well before this.
            "--time-to-teleport", "300", "--ignore-route-errors", "true",
            "--begin", "0", "--additional-files", str(vehicle_type_file(self.config.traffic)),
        ]
        if self.config.lateral_resolution is not None:
            args += ["--lateral-resolution", str(self.config.lateral_resolution)]
        libsumo.start(args)
        self._running = True
        self._sumo_ego.add(self.route, self._data.lane_index, ego, self.config.routes.max_snap_distance)
        self._ego_route_stale = False
        pedestrian = self.config.traffic.pedestrian_type
        self._person_size = (libsumo.vehicletype.getLength(pedestrian), libsumo.vehicletype.getWidth(pedestrian))
        # Placed before the first step, so SUMO inserts them in it and the reset's snapshot shows them.
        self._traffic.spawn(vehicles, pedestrians, self.route.points[0])
        libsumo.simulationStep()
        subscribe_agents(EGO, self.config.perception_radius)

    def _advance(self, ego) -> None:
        self._sumo_ego.move(ego)
        geometry = self.config.ego.geometry
        self._walker_yield.update(self.time, ego, geometry.length, geometry.width, self._walkers,
                                  self.config.step_length)
        for person, (x, y) in self._held.items():
            libsumo.person.moveToXY(person, "", x, y, keepRoute=2)  # else SUMO walks it on from there
        libsumo.simulationStep()
        if self._steps % 10 == 9:  # once a simulated second
            self._traffic.remove_stuck(EGO)
            self._traffic.replenish(EGO)

    def _guard(self, action, what: str):
        try:
            return action()
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as error:
            self._shutdown()
            raise WorldError(f"SUMO failed while {what} (town {self._data.town.name if self._data else '?'}): {error}") from error

    def _shutdown(self) -> None:
        global _active
        if self._running:
            self._running = False
            try:
                libsumo.close()
            except (libsumo.TraCIException, libsumo.FatalTraCIError):
                pass  # the simulation is already gone; nothing more to release
        if _active is not None and _active() is self:
            _active = None

    # --- the town --------------------------------------------------------------------------------

    def _town(self, town: str | Path) -> TownIndex:
        key = str(town)
        if key not in self._towns:
            cache = Path(self.config.cache_dir) if self.config.cache_dir else None
            try:
                built = load_town(town, cache)
                net = read_net(built.net_path)
            except (TownError, OSError) as error:
                raise WorldError(f"could not load town {town}: {error}") from error
            self._towns[key] = TownIndex.build(built, net, self.config.rules.offroad_tolerance)
        return self._towns[key]

    # --- what the step produced --------------------------------------------------------------------

    def _observe(self, ego, first: bool = False) -> Snapshot:
        data = self._data
        time = self.time
        vehicles, pedestrians, self._walkers = self._guard(
            lambda: read_agents(EGO, data, self._held, self._sumo_ego.front(ego), self.config.perception_radius,
                                self._person_size),
            "reading agents")
        progress = self._tracker.update(ego.x, ego.y, ego.yaw)
        signals, red_lines, stop_lines = self._guard(
            lambda: read_signals(data, self.route, ego, progress.distance_along, self.config.signal_radius,
                                 self.config.ego.geometry.length, self._rules.owes_stop),
            "reading lights")
        if first:
            events = StepEvents()
        else:
            rules, previous = self._rules, self._previous
            events = StepEvents(
                collision_vehicle=rules.collisions(time, ego, vehicles),
                collision_pedestrian=rules.collisions(time, ego, pedestrians),
                collision_static=rules.off_road(ego),
                red_light=rules.red_light(previous, ego, red_lines),
                stop_sign=rules.stop_sign(previous, ego, stop_lines),
                route_deviation=rules.deviation(progress, self._last_driven, self._tracker.arc[-1]),
                blocked=rules.blocked(time, ego),
                route_completed=rules.completed(progress, ego, self.route),
                timeout=rules.timeout(time, self._time_limit),
            )
        self._previous = ego
        if self._pieces is not None and self._tracker.arc[-1] - progress.distance_along < self.config.route_extend_remaining:
            self.route, self._pieces = extend_route(data.graph, self.route, self._pieces, self._rng, self.config.routes)
            self._tracker.replace(self.route)
            self._ego_route_stale = True
        if self._ego_route_stale:
            self._ego_route_stale = not self._sumo_ego.follow(self.route)
        return Snapshot(time, ego, vehicles, pedestrians, signals, events, progress)
