"""The referee: the rules of the road (``common.sim.rules``) applied on the env side, to what a world reports.

A world (``common.sim.backend``) only reports state: each ego's ``Snapshot`` (its car, the agents near it,
the lights and stop signs near it with their stop lines, its progress along its route) and the town's
``RoadMap``. The referee judges that state step by step, for every backend alike: collisions, leaving the
drivable area (``common.sim.drivable``, rasterised from the road map), red lights, stop signs, route
deviation, blockage, completion and the route timeout become the step's ``Snapshot.events``, and a stop
sign reads "stop" while the ego still owes it a stop, "off" after (as the rules stood before the step, so
one step late at most). A standing ego is idle, for the training blockage, where the reward's desired
speed is the road's own (``common.sim.reward.asks_to_wait``): nothing the ego must wait for. A backend may
report events of its own (a simulator's collision sensor, the tests' scripted fake world); the referee adds
what the rules find to them.

``Refereed`` wraps a world and judges every snapshot it hands out, one ``Referee`` per ego: PlanRLEnv and
TownVectorEnv drive their world through it (``common.sim.env_start.env_world``), and so can a test.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from common.sim.backend import EgoView, RouteWish, WorldBackend
from common.sim.drivable import DrivableArea
from common.sim.reward import RewardConfig, asks_to_wait
from common.sim.rules import RuleChecker, RulesConfig, route_time_limit
from common.sim.state import RoadMap, Route, Signal, Snapshot, StepEvents
from common.vehicle import VehicleControl, VehicleGeometry


class Referee:
    """The rules of one ego's episode: ``start`` on its first snapshot, ``judge`` on every later one."""

    def __init__(self, rules: RulesConfig, geometry: VehicleGeometry, step_length: float,
                 reward: RewardConfig = RewardConfig()) -> None:
        self.rules, self.geometry, self.step_length, self.reward = rules, geometry, step_length, reward
        self._checker: RuleChecker | None = None
        self._previous = None
        self._time_limit: float | None = None
        self._route: Route | None = None
        self._route_length = 0.0

    def start(self, snapshot: Snapshot, route: Route, drivable: DrivableArea) -> Snapshot:
        """A new episode on ``route`` in a town whose drivable area is ``drivable``; its first snapshot judged
        (no events but the backend's own)."""
        self._checker = RuleChecker(self.rules, drivable, self.geometry.length, self.geometry.width)
        self._time_limit = route_time_limit(self.rules, route.length)  # the route as placed, not as extended
        self._previous = snapshot.ego
        return dataclasses.replace(snapshot, signals=self._stop_states(snapshot.signals))

    def judge(self, snapshot: Snapshot, route: Route) -> Snapshot:
        """``snapshot``, the state one step left, with the step's events and the stop signs' states;
        ``route``: the ego's route now (an endless one may have grown)."""
        if self._checker is None:
            raise RuntimeError("Referee.judge() before start(): a new episode starts the rules")
        if route is not self._route:
            self._route, self._route_length = route, route.length
        rules, previous, ego, time = self._checker, self._previous, snapshot.ego, snapshot.time
        signals = self._stop_states(snapshot.signals)  # before this step's stop-sign check, as drawn
        red_lines = [s.stop for s in signals if s.kind == "light" and s.state == "red" and s.stop is not None]
        stop_lines = [s.stop for s in signals if s.kind == "stop_sign" and s.stop is not None]
        driven = 0.5 * (ego.speed + previous.speed) * self.step_length
        idle = (ego.speed < self.rules.blocked_speed  # the snapshot built only for a standing ego
                and stands_idle(dataclasses.replace(snapshot, signals=signals), self.rules, self.reward))
        found = StepEvents(
            collision_vehicle=rules.collisions(time, ego, snapshot.vehicles),
            collision_pedestrian=rules.pedestrian_collisions(time, ego, snapshot.pedestrians),
            collision_static=rules.off_road(ego),
            red_light=rules.red_light(previous, ego, red_lines),
            stop_sign=rules.stop_sign(previous, ego, stop_lines),
            route_deviation=rules.deviation(snapshot.progress, driven, self._route_length),
            blocked=rules.blocked(time, ego, idle),
            route_completed=rules.completed(snapshot.progress, ego, route),
            timeout=rules.timeout(time, self._time_limit),
        )
        self._previous = ego
        return dataclasses.replace(snapshot, signals=signals, events=_together(snapshot.events, found))

    def _stop_states(self, signals: tuple[Signal, ...]) -> tuple[Signal, ...]:
        if not any(s.kind == "stop_sign" and s.stop is not None for s in signals):
            return signals
        owes = self._checker.owes_stop
        return tuple(dataclasses.replace(s, state="stop" if owes(s.stop.lane) else "off")
                     if s.kind == "stop_sign" and s.stop is not None else s for s in signals)


def stands_idle(snapshot: Snapshot, rules: RulesConfig, reward: RewardConfig) -> bool:
    """The ego stands where nothing asks it to wait, for the training blockage (``RulesConfig.idle_time``);
    ``snapshot`` as the reward sees it (stop signs in the states the rules give them)."""
    return (rules.idle_time is not None and snapshot.ego.speed < rules.blocked_speed
            and not asks_to_wait(snapshot, reward))


def _together(reported: StepEvents, found: StepEvents) -> StepEvents:
    """The backend's own events and the referee's, each collision once."""
    if reported == StepEvents():
        return found
    merged = {}
    for field in dataclasses.fields(StepEvents):
        mine, theirs = getattr(reported, field.name), getattr(found, field.name)
        merged[field.name] = (tuple(dict.fromkeys(mine + theirs)) if isinstance(mine, tuple)
                              else bool(mine or theirs))
    return StepEvents(**merged)


class Refereed:
    """A world whose snapshots are judged, one ``Referee`` per ego: the ``WorldBackend`` protocol; any other
    member (SUMO's ``hold_pedestrian``, ``lane_graph``, ...) is the wrapped world's."""

    def __init__(self, world: WorldBackend, rules: RulesConfig, geometry: VehicleGeometry,
                 step_length: float, reward: RewardConfig = RewardConfig()) -> None:
        self.world = world
        self.rules, self.geometry, self.step_length, self.reward = rules, geometry, step_length, reward
        self._referees: list[Referee] = []
        self._areas: dict[int, tuple[RoadMap, DrivableArea]] = {}
        """id(road map) -> (the map, kept so the id stays its own; its drivable area)."""

    def __getattr__(self, name: str) -> Any:
        if name == "world":  # not set yet (a copy being built): no wrapped world to ask
            raise AttributeError(name)
        return getattr(self.world, name)

    @property
    def road_map(self) -> RoadMap | None:
        return self.world.road_map

    @property
    def route(self) -> Route | None:
        return self.world.route

    @property
    def distance_driven(self) -> float:
        return self.world.distance_driven

    def reset(self, town, seed: int, vehicles: int = 0, pedestrians: int = 0, route: RouteWish = None) -> Snapshot:
        return self.reset_egos(town, seed, vehicles, pedestrians, [route])[0]

    def reset_egos(self, town, seed: int, vehicles: int = 0, pedestrians: int = 0,
                   routes: list[RouteWish] | tuple[RouteWish, ...] = (None,)) -> list[Snapshot]:
        snapshots = self.world.reset_egos(town, seed, vehicles, pedestrians, routes)
        while len(self._referees) < len(snapshots):
            self._referees.append(Referee(self.rules, self.geometry, self.step_length, self.reward))
        drivable = self.drivable()
        return [self._referees[k].start(snapshot, self.world.ego(k).route, drivable)
                for k, snapshot in enumerate(snapshots)]

    def step(self, control: VehicleControl) -> Snapshot:
        return self.step_egos([control])[0]

    def step_egos(self, controls: list[VehicleControl]) -> list[Snapshot]:
        snapshots = self.world.step_egos(controls)
        return [self._referees[k].judge(snapshot, self.world.ego(k).route) for k, snapshot in enumerate(snapshots)]

    def replace_ego(self, index: int) -> Snapshot:
        snapshot = self.world.replace_ego(index)
        return self._referees[index].start(snapshot, self.world.ego(index).route, self.drivable())

    def ego(self, index: int) -> EgoView:
        return self.world.ego(index)

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> Refereed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def drivable(self) -> DrivableArea:
        """The running town's drivable area, grown by ``offroad_tolerance``; rasterised once per road map."""
        road_map = self.world.road_map
        if id(road_map) not in self._areas:
            self._areas[id(road_map)] = (road_map, DrivableArea.from_road_map(
                road_map, tolerance=self.rules.offroad_tolerance))
        return self._areas[id(road_map)][1]


def refereed(world: Any) -> Refereed:
    """A world judged by the rules of its own settings (``world.config``, a ``WorldConfig``, as SUMO's
    ``World`` has), as its tests and benchmarks drive it without an env."""
    config = world.config
    return Refereed(world, config.rules, config.ego.geometry, config.step_length)
