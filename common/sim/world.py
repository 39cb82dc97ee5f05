"""The driving world: a SUMO town with traffic, our ego vehicle, its route and the rules, stepped at 10 Hz.

    world = World(WorldConfig())
    snapshot = world.reset("grid_two_lane", seed=1, vehicles=40, pedestrians=60)
    while not snapshot.events.terminal_event():
        snapshot = world.step(VehicleControl(throttle=0.3))
    world.close()

Each step: the ego model (``common.sim.ego``) integrates the control over 0.1 s; the ego is mirrored into
SUMO with ``moveToXY(keepRoute=2)`` so NPCs brake for it and yield to it (the sublane model is on, so a
lane-straddling ego is seen by both lanes, ``../shared/notes/sumo.md`` A3); SUMO advances; agents within
``perception_radius`` on the ego's level (not on a bridge over it) come back through context subscriptions; lights and stop signs near the ego are read;
the rules (``common.sim.rules``) run. A reset starts SUMO afresh with the seed, so a seed and the same
controls give the same episode (``loadState`` replays are not reproducible, sumo.md A4).

SUMO's walkers keep to sidewalks, walking areas and crossings; one standing on a car lane (a staged
jaywalker) is placed with ``hold_pedestrian``. SUMO files a person moved off its pedestrian network under
the edge it left, however far away, and a context subscription gathers persons by the edges near the ego,
so the world reads held walkers directly (a person moved there with ``libsumo.person.moveToXY`` instead
is missing from the snapshot, so from the BEV, the hazard rule and the collision check). ``on_road`` is
true for a walker on a crossing by SUMO's edge, or whose centre is on a car lane by position: imported
towns' walking areas overlap turning lanes, and SUMO's lane type would hide walkers standing there.
Walkers wait for the ego rather than walk into it (``common.sim.walkers``); NPC junction behaviour is set
in a SUMO type file (``common.sim.traffic``). Traffic is placed before SUMO's first step, so the reset's
snapshot already shows it.

libsumo holds one simulation per process and a second start silently replaces the first, so only one
open World per process is allowed. A SUMO failure raises WorldError naming the cause; the world is then
closed and the next reset rebuilds it.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import weakref
from pathlib import Path

import cv2
import libsumo
import numpy as np
from libsumo import constants as tc

from common.sim.ego import EgoModel, EgoModelConfig
from common.sim.road_map import DrivableArea, build_road_map, is_car_lane, lane_polygon, read_net
from common.sim.routes import LaneGraph, LanePiece, RouteError, RoutesConfig, extend_route, plan_route, random_route
from common.sim.rules import RouteTracker, RuleChecker, RulesConfig, StopLine, route_time_limit
from common.sim.state import Boxes, RoadMap, Route, Signal, SignalState, Snapshot, StepEvents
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


@dataclasses.dataclass(frozen=True)
class _LightLane:
    """An incoming lane controlled by a traffic light."""

    tls: str
    stop: StopLine
    link_by_next: dict[str, int]
    """First lane after the stop line (internal or not) → the TLS link index that governs it."""
    default_link: int
    """The straight-on link, shown when the ego's route does not use this lane."""


@dataclasses.dataclass
class _TownData:
    """Everything about a town that does not change between episodes."""

    town: Town
    road_map: RoadMap
    drivable: DrivableArea
    graph: LaneGraph
    lights: list[_LightLane]
    light_middles: np.ndarray
    """(M, 2) midpoints of the ``lights`` stop lines, for one vectorised distance test per step."""
    stops: list[StopLine]
    stop_middles: np.ndarray
    sidewalks: dict[str, tuple[np.ndarray, float]]
    crossings: dict[str, tuple[np.ndarray, float]]
    """Crossing edge id → (centre line, width)."""
    road_surface: DrivableArea
    lane_index: dict[str, int]


_VEHICLE_VARS = (tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH)
# Not length/width: libsumo 1.28 files those under the person type id (sumo.md A2).
_PERSON_VARS = (tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ROAD_ID)
_LEVEL_GAP = 4.0
_LEVEL_GRADE = 0.15
"""An agent more than _LEVEL_GAP above or below the ego, and steeper from it than any road's grade,
is on another level: a bridge over the ego's road (Town04's interchanges), out of its world."""
_EGO = "ego"
_TURN_SWEPT_WIDTH = 3.0
"""Width of the band a car sweeps along a junction lane, its width with a margin for corner cutting [m]."""
_ROAD_DEPTH = 0.2
"""How far inside the car surface a walker's centre must be to count as on the road [m]. Walking areas of
imported towns overlap turning lanes, and walkers waiting there stand where a turning car drives."""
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
        self._towns: dict[str, _TownData] = {}
        self._data: _TownData | None = None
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
        geometry = self.config.ego.geometry
        libsumo.vehicletype.copy("DEFAULT_VEHTYPE", "ego_type")
        libsumo.vehicletype.setLength("ego_type", geometry.length)
        libsumo.vehicletype.setWidth("ego_type", geometry.width)
        first_lane = next((lane for lane in self.route.lanes if not lane.startswith(":")), None)
        if first_lane is None:  # a hand-made Route without lane ids
            first_lane, _ = self._data.graph.locate(self.route.points[0], ego.yaw, self.config.routes.max_snap_distance)
        pedestrian = self.config.traffic.pedestrian_type
        self._person_size = (libsumo.vehicletype.getLength(pedestrian), libsumo.vehicletype.getWidth(pedestrian))
        edges = self._ego_edges()
        libsumo.route.add("ego_route", edges if edges else [self._data.graph.edge_of[first_lane]])
        self._ego_route_stale = False
        libsumo.vehicle.add(_EGO, "ego_route", typeID="ego_type", departLane=str(self._data.lane_index[first_lane]),
                            departPos="0", departSpeed="0")
        libsumo.vehicle.setSpeedMode(_EGO, 0)
        libsumo.vehicle.setLaneChangeMode(_EGO, 0)
        self._move_ego(ego)
        # Placed before the first step, so SUMO inserts them in it and the reset's snapshot shows them.
        self._traffic.spawn(vehicles, pedestrians, self.route.points[0])
        libsumo.simulationStep()
        libsumo.vehicle.subscribeContext(_EGO, tc.CMD_GET_VEHICLE_VARIABLE, self.config.perception_radius, _VEHICLE_VARS)
        libsumo.vehicle.subscribeContext(_EGO, tc.CMD_GET_PERSON_VARIABLE, self.config.perception_radius, _PERSON_VARS)

    def _ego_edges(self) -> list[str]:
        """The SUMO edges of the ego's route. SUMO must know where the ego goes next: only then does it
        register the ego as approaching its next junction, so NPCs with lower priority yield to it there
        instead of turning into it (with a one-edge route the ego was a foe only once inside)."""
        edges: list[str] = []
        for lane in self.route.lanes:
            edge = self._data.graph.edge_of.get(lane)
            if edge is not None and not lane.startswith(":") and (not edges or edges[-1] != edge):
                edges.append(edge)
        return edges

    def _extend_ego_route(self) -> bool:
        """Give SUMO the extended route; False while the ego is inside a junction or off its route,
        where SUMO takes no new route (it must start on the vehicle's edge)."""
        edges = self._ego_edges()
        current = libsumo.vehicle.getRoadID(_EGO)
        if current not in edges:
            return False
        try:
            libsumo.vehicle.setRoute(_EGO, edges[edges.index(current):])
        except libsumo.TraCIException:
            return False
        return True

    def _front(self, ego) -> tuple[float, float]:
        """The ego's front bumper centre: where SUMO places it, and the centre of the perception radius."""
        half = self.config.ego.geometry.length / 2
        return ego.x + half * math.cos(ego.yaw), ego.y + half * math.sin(ego.yaw)

    def _move_ego(self, ego) -> None:
        front_x, front_y = self._front(ego)
        # angle clockwise from north in degrees
        libsumo.vehicle.moveToXY(_EGO, "", -1, front_x, front_y, 90.0 - math.degrees(ego.yaw), keepRoute=2)
        libsumo.vehicle.setSpeed(_EGO, max(ego.speed, 0.0))

    def _advance(self, ego) -> None:
        self._move_ego(ego)
        geometry = self.config.ego.geometry
        self._walker_yield.update(self.time, ego, geometry.length, geometry.width, self._walkers,
                                  self.config.step_length)
        for person, (x, y) in self._held.items():
            libsumo.person.moveToXY(person, "", x, y, keepRoute=2)  # else SUMO walks it on from there
        libsumo.simulationStep()
        if self._steps % 10 == 9:  # once a simulated second
            self._traffic.remove_stuck(_EGO)
            self._traffic.replenish(_EGO)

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

    def _town(self, town: str | Path) -> _TownData:
        key = str(town)
        if key not in self._towns:
            cache = Path(self.config.cache_dir) if self.config.cache_dir else None
            try:
                built = load_town(town, cache)
                net = read_net(built.net_path)
            except (TownError, OSError) as error:
                raise WorldError(f"could not load town {town}: {error}") from error
            road_map = build_road_map(net, built.name)
            self._towns[key] = _TownData(
                town=built,
                road_map=road_map,
                drivable=DrivableArea.from_road_map(road_map, tolerance=self.config.rules.offroad_tolerance),
                graph=LaneGraph(net),
                lights=(lights := _traffic_lights(net)),
                light_middles=np.array([light.stop.middle for light in lights]).reshape(-1, 2),
                stops=(stops := _stop_lines(net)),
                stop_middles=np.array([stop.middle for stop in stops]).reshape(-1, 2),
                sidewalks={
                    lane.getID(): (np.asarray(lane.getShape()), lane.getLength())
                    for edge in net.getEdges() if edge.getFunction() == ""
                    for lane in edge.getLanes() if lane.allows("pedestrian") and not lane.allows("passenger")
                },
                crossings={
                    edge.getID(): (np.asarray(edge.getLanes()[0].getShape()), edge.getLanes()[0].getWidth())
                    for edge in net.getEdges() if edge.getFunction() == "crossing"
                },
                road_surface=_road_surface(road_map, net),
                lane_index={
                    lane.getID(): lane.getIndex() for edge in net.getEdges() for lane in edge.getLanes()
                },
            )
        return self._towns[key]

    # --- what the step produced --------------------------------------------------------------------

    def _observe(self, ego, first: bool = False) -> Snapshot:
        data = self._data
        time = self.time
        vehicles, pedestrians = self._guard(lambda: self._agents(ego), "reading agents")
        progress = self._tracker.update(ego.x, ego.y, ego.yaw)
        signals, red_lines, stop_lines = self._guard(lambda: self._signals(ego, progress.distance_along), "reading lights")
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
            self._ego_route_stale = not self._extend_ego_route()
        return Snapshot(time, ego, vehicles, pedestrians, signals, events, progress)

    def _agents(self, ego) -> tuple[Boxes, Boxes]:
        vehicle_rows, persons = [], {}
        self._walkers = []
        found = libsumo.vehicle.getContextSubscriptionResults(_EGO)
        ego_z = found.get(_EGO, {}).get(tc.VAR_POSITION3D, (0.0, 0.0, 0.0))[2]
        for agent, values in found.items():
            if agent == _EGO or tc.VAR_POSITION3D not in values:
                continue  # the ego itself, or the person-type entry of the libsumo size bug
            (x, y, z), angle, speed = values[tc.VAR_POSITION3D], values[tc.VAR_ANGLE], values[tc.VAR_SPEED]
            rise = abs(z - ego_z)
            if rise > _LEVEL_GAP and rise > _LEVEL_GRADE * math.hypot(x - ego.x, y - ego.y):
                continue
            yaw = math.radians(90.0 - angle)
            if tc.VAR_LENGTH in values:
                length, width = values[tc.VAR_LENGTH], values[tc.VAR_WIDTH]
                # front bumper → box centre
                vehicle_rows.append((agent, x - length / 2 * math.cos(yaw), y - length / 2 * math.sin(yaw), yaw, speed, length, width))
            else:
                persons[agent] = (agent, x, y, yaw, speed, values[tc.VAR_ROAD_ID] in self._data.crossings)
                self._walkers.append(Walker(agent, x, y, yaw, values[tc.VAR_ROAD_ID]))
        front_x, front_y = self._front(ego)
        for person in self._held:
            x, y = libsumo.person.getPosition(person)
            if math.hypot(x - front_x, y - front_y) <= self.config.perception_radius:
                yaw = math.radians(90.0 - libsumo.person.getAngle(person))
                on_crossing = libsumo.person.getRoadID(person) in self._data.crossings
                persons[person] = (person, x, y, yaw, libsumo.person.getSpeed(person), on_crossing)
        vehicle_rows.sort()
        pedestrians = _person_boxes(sorted(persons.values()), self._person_size)
        # Where the walker stands decides, not SUMO's lane type: imported walking areas overlap car lanes.
        pedestrians.on_road[:] |= self._data.road_surface.contains(pedestrians.xy)
        return _boxes(vehicle_rows), pedestrians

    def _signals(self, ego, distance_along: float):
        """Signals near the ego, and the red and stop lines the rules test this step."""
        data = self._data
        position = np.array([ego.x, ego.y])
        radius = self.config.signal_radius
        ahead = self._route_lanes_ahead(distance_along)
        signals, red_lines, stop_lines = [], [], []
        states: dict[str, str] = {}
        near_lights = np.flatnonzero(np.linalg.norm(data.light_middles - position, axis=1) < radius)
        for k in near_lights:
            light = data.lights[k]
            if light.tls not in states:
                states[light.tls] = libsumo.trafficlight.getRedYellowGreenState(light.tls)
            route_pos = ahead.get(light.stop.lane)
            link = light.default_link if route_pos is None else light.link_by_next.get(route_pos[1], light.default_link)
            colours = states[light.tls]
            state = _light_state(colours[link]) if link < len(colours) else "off"
            affects, distance = _along(route_pos, distance_along)
            signals.append(Signal("light", light.stop.line, state, affects, distance))
            if state == "red":
                red_lines.append(light.stop)
        for k in np.flatnonzero(np.linalg.norm(data.stop_middles - position, axis=1) < radius):
            stop = data.stops[k]
            affects, distance = _along(ahead.get(stop.lane), distance_along)
            # As the rules stood before this step: one step late at most.
            state: SignalState = "stop" if self._rules.owes_stop(stop.lane) else "off"
            signals.append(Signal("stop_sign", stop.line, state, affects, distance))
            stop_lines.append(stop)
        return tuple(signals), red_lines, stop_lines

    def _route_lanes_ahead(self, distance_along: float) -> dict[str, tuple[float, str]]:
        """Lane → (route arc length of its end, the lane after it) for lanes ending ahead on the route."""
        route = self.route
        ahead = {}
        limit = distance_along + self.config.signal_radius
        first = bisect.bisect_left(route.lane_ends, distance_along - self.config.ego.geometry.length)
        for k in range(first, len(route.lanes)):
            lane, end = route.lanes[k], route.lane_ends[k]
            if end > limit:
                break
            if lane not in ahead:
                ahead[lane] = (end, route.lanes[k + 1] if k + 1 < len(route.lanes) else "")
        return ahead


def _along(route_pos, distance_along: float) -> tuple[bool, float]:
    if route_pos is None or route_pos[0] < distance_along:
        return False, math.inf
    return True, float(route_pos[0] - distance_along)


def _light_state(char: str) -> SignalState:
    if char in "Gg":
        return "green"
    if char in "yYu":
        return "yellow"
    if char in "rRs":
        return "red"
    return "off"


def _boxes(rows) -> Boxes:
    if not rows:
        return Boxes.empty()
    ids, x, y, yaw, speed, length, width = zip(*rows)
    return Boxes(tuple(ids), np.stack([x, y], axis=1), np.array(yaw), np.array(speed), np.array(length), np.array(width))


def _person_boxes(rows, size: tuple[float, float]) -> Boxes:
    if not rows:
        return dataclasses.replace(Boxes.empty(), on_road=np.zeros(0, bool))
    ids, x, y, yaw, speed, on_road = zip(*rows)
    n = len(ids)
    return Boxes(
        tuple(ids), np.stack([x, y], axis=1), np.array(yaw), np.array(speed),
        np.full(n, size[0]), np.full(n, size[1]), np.array(on_road, bool),
    )


def _road_surface(road_map: RoadMap, net) -> DrivableArea:
    """Where cars drive, shrunk by ``_ROAD_DEPTH``: a walker whose centre is here stands on the road.

    Car lanes at their width; junction lanes only as wide as a car sweeps (``_TURN_SWEPT_WIDTH``): SUMO
    draws a turning lane at full lane width across the corner's walking area, where walkers wait for
    their green beside, not in, the path of turning cars."""
    polygons = []
    for edge in net.getEdges():
        for lane in edge.getLanes():
            if is_car_lane(lane):
                width = lane.getWidth() if edge.getFunction() == "" else min(lane.getWidth(), _TURN_SWEPT_WIDTH)
                polygons.append(lane_polygon(np.asarray(lane.getShape()), width))
    area = DrivableArea.from_road_map(dataclasses.replace(road_map, drivable=tuple(polygons)), tolerance=0.0)
    depth = int(round(_ROAD_DEPTH / area.resolution))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * depth + 1, 2 * depth + 1))
    return dataclasses.replace(area, mask=cv2.erode(area.mask, disc))


def _traffic_lights(net) -> list[_LightLane]:
    lanes: dict[str, tuple[str, StopLine, dict[str, int], list[int]]] = {}
    for edge in net.getEdges():
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if not is_car_lane(lane):
                continue
            for connection in lane.getOutgoing():
                tls, index = connection.getTLSID(), connection.getTLLinkIndex()
                if not tls or index < 0 or not is_car_lane(connection.getToLane()):
                    continue
                if lane.getID() not in lanes:
                    stop = StopLine.at_lane_end(lane.getID(), np.asarray(lane.getShape()), lane.getWidth())
                    lanes[lane.getID()] = (tls, stop, {}, [index])
                _, _, by_next, default = lanes[lane.getID()]
                by_next[connection.getViaLaneID() or connection.getToLane().getID()] = index
                by_next[connection.getToLane().getID()] = index
                if connection.getDirection() == "s":
                    default[0] = index
    return [_LightLane(tls, stop, by_next, default[0]) for tls, stop, by_next, default in lanes.values()]


def _stop_lines(net) -> list[StopLine]:
    stops = []
    for edge in net.getEdges():
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if is_car_lane(lane) and any(c.getState() in ("s", "w") for c in lane.getOutgoing()):
                stops.append(StopLine.at_lane_end(lane.getID(), np.asarray(lane.getShape()), lane.getWidth()))
    return stops
