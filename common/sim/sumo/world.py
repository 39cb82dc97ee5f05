"""The driving world: a SUMO town with traffic, our ego vehicle, its route and the rules, stepped at 10 Hz.

    world = World(WorldConfig())
    snapshot = world.reset("grid_two_lane", seed=1, vehicles=40, pedestrians=60)
    while not snapshot.events.terminal_event():
        snapshot = world.step(VehicleControl(throttle=0.3))
    world.close()

Each step: the ego model (``common.sim.ego``) integrates the control over 0.1 s; the ego is mirrored into
SUMO (``common.sim.sumo.ego_vehicle``) so NPCs brake for it and yield to it (the sublane model is on, so a
lane-straddling ego is seen by both lanes, ``../shared/notes/sumo.md`` A3); SUMO advances; the agents
within ``perception_radius`` and the lights and stop signs near the ego are read (``common.sim.sumo.perception``).
The world only reports that state: the rules judge it on the env side (``common.sim.referee``), so its
snapshots carry no events; drive it through ``Refereed`` to have them. What a town holds that no episode changes is built once per town
(``common.sim.sumo.town_index``). A reset starts SUMO afresh with the seed, so a seed and the same controls
give the same episode (``loadState`` replays are not reproducible, sumo.md A4).

SUMO's walkers keep to sidewalks, walking areas and crossings; one standing on a car lane (a staged
jaywalker) is placed with ``hold_pedestrian`` and kept there each step (``common.sim.sumo.perception`` says
why held walkers are read one by one). Walkers wait for the ego rather than walk into it
(``common.sim.sumo.walkers``); NPC junction behaviour is set in a SUMO type file (``common.sim.sumo.traffic``).
Traffic is placed before SUMO's first step, so the reset's snapshot already shows it.

A town may hold several egos at once (``reset_egos``, ``step_egos``; ``common.sim.sumo.world_ego`` holds
what is each ego's own): one SUMO step moves them all, each sees the others as vehicles (they are
vehicles to SUMO) and has its own route and episode clock; ``replace_ego`` starts a new episode
for one ego on a new random route, away from the other egos and from traffic, while the town goes on.
The plain ``reset``/``step`` drive one ego, as the evaluation benchmarks define an episode.

libsumo holds one simulation per process and a second start silently replaces the first, so only one
open World per process is allowed. A SUMO failure raises WorldError naming the cause; the world is then
closed and the next reset rebuilds it.
"""

from __future__ import annotations

import math
import weakref
from pathlib import Path

import libsumo
import numpy as np

from common.sim.backend import RouteWish
from common.sim.sumo.road_map import read_net
from common.sim.routes import LaneGraph, LanePiece, RouteError, plan_route, point_at
from common.sim.rules import StopLine
from common.sim.state import RoadMap, Route, Snapshot
from common.sim.sumo.ego_vehicle import ego_id
from common.sim.sumo.town_index import TownIndex
from common.sim.sumo.towns import Town, TownError, load_town
from common.sim.sumo.traffic import Traffic, vehicle_type_file
from common.sim.sumo.world_config import WorldConfig  # re-exported: the settings live apart from SUMO
from common.sim.sumo.world_ego import WorldEgo
from common.vehicle import VehicleControl


class WorldError(RuntimeError):
    """The simulation failed or was misused; the message says what happened and what to do."""


_active: weakref.ref[World] | None = None
"""The World holding this process's libsumo simulation; weak, so a World dropped unclosed frees it."""


class World:
    """One SUMO simulation with one or more egos; see the module docstring."""

    def __init__(self, config: WorldConfig = WorldConfig()) -> None:
        self.config = config
        self.road_map: RoadMap | None = None
        self._towns: dict[str, TownIndex] = {}
        self._data: TownIndex | None = None
        self._running = False
        self._person_size = (0.0, 0.0)
        self._held: dict[str, tuple[float, float]] = {}
        self._all_egos = [WorldEgo(config, ego_id(0))]  # kept: whoever holds one keeps it across resets
        self._egos = self._all_egos[:1]
        """The egos of the running town."""
        self._town_steps = 0
        self._rng = np.random.default_rng(0)

    # --- episode ---------------------------------------------------------------------------------

    def reset(
        self,
        town: str | Path,
        seed: int,
        vehicles: int = 0,
        pedestrians: int = 0,
        route: RouteWish = None,
    ) -> Snapshot:
        """Start an episode of one ego in ``town`` (a shipped name, a .xodr or a .net.xml).

        ``route``: None for a random long route that is extended as it runs out; a Route to drive as
        given; or (N, 2) x, y / (N, 3) x, y, heading waypoints to route through with A*.
        """
        return self.reset_egos(town, seed, vehicles, pedestrians, [route])[0]

    def reset_egos(
        self, town: str | Path, seed: int, vehicles: int = 0, pedestrians: int = 0,
        routes: list[RouteWish] | tuple[RouteWish, ...] = (None,),
    ) -> list[Snapshot]:
        """Start ``town`` afresh with one ego per entry of ``routes`` (each as ``reset``'s ``route``; random
        routes start apart, ``ego_spacing``); their first snapshots, in order."""
        global _active
        holder = _active() if _active is not None else None
        if holder is not None and holder is not self and holder._running:
            raise WorldError(
                "another World in this process holds the libsumo simulation; libsumo runs one simulation "
                "per process (close the other World, or run worlds in separate processes)"
            )
        if not routes:
            raise ValueError("a town needs at least one ego: give reset_egos one route (or None) per ego")
        self._shutdown()
        data = self._town(town)
        self._data, self.road_map = data, data.road_map
        rng = np.random.default_rng(seed)
        while len(self._all_egos) < len(routes):
            self._all_egos.append(WorldEgo(self.config, ego_id(len(self._all_egos))))
        self._egos = self._all_egos[:len(routes)]
        starts: list[np.ndarray] = []
        for ego, wanted in zip(self._egos, routes):
            route, pieces = self._draw_route(rng, wanted, np.array(starts).reshape(-1, 2), np.zeros((0, 2)))
            ego.place(data, route, pieces, rng)
            starts.append(route.points[0])
        self._rng = rng
        self._held = {}
        traffic = Traffic(
            {lane: (data.graph.shapes[lane], data.graph.lengths[lane]) for lane in data.graph.lanes},
            data.sidewalks, rng, self.config.traffic,
        )
        if vehicles < 0 or pedestrians < 0:
            raise ValueError(f"traffic counts must be non-negative, got {vehicles} vehicles, {pedestrians} pedestrians")
        self._traffic = traffic
        self._guard(lambda: self._start_sumo(seed, np.array(starts), vehicles, pedestrians),
                    "starting SUMO with its traffic")
        _active = weakref.ref(self)
        self._town_steps = 0
        return [self._guard(lambda ego=ego: ego.observe(self._held, self._person_size), "reading agents")
                for ego in self._egos]

    def step(self, control: VehicleControl) -> Snapshot:
        """Advance 0.1 s with the (one) ego driven by ``control``."""
        return self.step_egos([control])[0]

    def step_egos(self, controls: list[VehicleControl]) -> list[Snapshot]:
        """Advance 0.1 s with ego k driven by ``controls[k]``; the egos' snapshots, in order."""
        if not self._running:
            raise WorldError("step() before reset(), or after close() or a SUMO failure: call reset() first")
        if len(controls) != len(self._egos):
            raise ValueError(f"one control per ego: the town has {len(self._egos)} egos, got {len(controls)} controls")
        states = [ego.drive(control) for ego, control in zip(self._egos, controls)]
        self._guard(lambda: self._advance(states), "stepping the simulation")
        for ego, state in zip(self._egos, states):
            ego.count(state)
        return [self._guard(lambda ego=ego: ego.observe(self._held, self._person_size), "reading agents")
                for ego in self._egos]

    def replace_ego(self, index: int) -> Snapshot:
        """Start a new episode for ego ``index`` on a new random route, the town going on; its first snapshot."""
        if not self._running:
            raise WorldError("replace_ego() before reset(), or after close() or a SUMO failure: call reset() first")
        ego = self._egos[index]
        others = np.array([[o.state.x, o.state.y] for o in self._egos if o is not ego]).reshape(-1, 2)

        def place() -> Snapshot:
            egos = {o.vehicle for o in self._egos}
            traffic = np.array([libsumo.vehicle.getPosition(v) for v in libsumo.vehicle.getIDList()
                                if v not in egos]).reshape(-1, 2)
            route, pieces = self._draw_route(self._rng, None, others, traffic)
            ego.move_to(route, pieces)
            return ego.observe(self._held, self._person_size)

        return self._guard(place, f"placing ego {index} on a new route")

    def ego(self, index: int) -> WorldEgo:
        """Ego ``index`` (its route, distance driven, config, road map), kept across resets."""
        while len(self._all_egos) <= index:
            self._all_egos.append(WorldEgo(self.config, ego_id(len(self._all_egos))))
        return self._all_egos[index]

    @property
    def egos(self) -> tuple[WorldEgo, ...]:
        """The egos of the running town."""
        return tuple(self._egos)

    @property
    def route(self) -> Route | None:
        """The (first) ego's route (replaced by a longer one when an endless route is extended)."""
        return self._egos[0].route

    @property
    def distance_driven(self) -> float:
        """Metres the (first) ego has driven this episode."""
        return self._egos[0].distance_driven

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
        """Simulated seconds since the (first) ego's episode began."""
        return self._egos[0].time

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

    def _draw_route(self, rng: np.random.Generator, wanted: RouteWish, egos: np.ndarray, traffic: np.ndarray
                    ) -> tuple[Route, list[LanePiece] | None]:
        """The route of an ego and, for a random one, its pieces; a random one starts ``ego_spacing`` from the
        (K, 2) ``egos`` and ``traffic.clearance`` from the (M, 2) ``traffic`` when a draw allows it."""
        if isinstance(wanted, Route):
            route, pieces = wanted, None
        elif wanted is not None:
            route, pieces = plan_route(self._data.graph, wanted, self.config.routes)[0], None
        else:  # random_route's draws, with the start redrawn (cheaply, before the route is built) near others
            graph, best, best_room = self._data.graph, None, -math.inf
            for _ in range(self.config.placement_tries if len(egos) or len(traffic) else 1):
                start = graph.random_start(rng)
                xy = point_at(graph.shapes[start[0]], start[1])
                room = min(_nearest(xy, egos) - self.config.ego_spacing,
                           _nearest(xy, traffic) - self.config.traffic.clearance)
                if room > best_room:
                    best, best_room = start, room
                if room >= 0:
                    break
            pieces = graph.random_pieces(best, self.config.routes.random_route_length, rng)
            route = graph.route(pieces, self.config.routes.spacing)
        if len(route.points) < 2:
            raise RouteError("the route has fewer than two points")
        return route, pieces

    def _start_sumo(self, seed: int, starts: np.ndarray, vehicles: int, pedestrians: int) -> None:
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
        for ego in self._egos:
            ego.add_to_sumo(ego.state)
        pedestrian = self.config.traffic.pedestrian_type
        self._person_size = (libsumo.vehicletype.getLength(pedestrian), libsumo.vehicletype.getWidth(pedestrian))
        # Placed before the first step, so SUMO inserts them in it and the reset's snapshot shows them.
        self._traffic.spawn(vehicles, pedestrians, starts, [ego.vehicle for ego in self._egos])
        libsumo.simulationStep()
        for ego in self._egos:
            ego.started(self._person_size[1])

    def _advance(self, states) -> None:
        for ego, state in zip(self._egos, states):
            ego.push(state)
        if len(self._egos) > 1:  # a walker one ego let go that another holds back waits on
            paused = [ego.paused for ego in self._egos]
            for k, ego in enumerate(self._egos):
                others = set().union(*(held for j, held in enumerate(paused) if j != k))
                for person in ego.resumed_while_paused(others):
                    libsumo.person.setSpeed(person, 0.0)
        for person, (x, y) in self._held.items():
            libsumo.person.moveToXY(person, "", x, y, keepRoute=2)  # else SUMO walks it on from there
        libsumo.simulationStep()
        if self._town_steps % 10 == 9:  # once a simulated second
            egos = [ego.vehicle for ego in self._egos]
            self._traffic.remove_stuck(egos)
            self._traffic.replenish(egos)
        self._town_steps += 1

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
            self._towns[key] = TownIndex.build(built, net)
        return self._towns[key]


def _nearest(point: np.ndarray, others: np.ndarray) -> float:
    """Distance from ``point`` to the nearest of the (N, 2) ``others``; inf when there are none [m]."""
    return float(np.linalg.norm(others - point, axis=1).min()) if len(others) else math.inf
