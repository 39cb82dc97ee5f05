"""An in-memory world for the env's logic tests: the ``common.sim.backend.WorldBackend`` protocol on a
straight two-lane road, with no simulator behind it.

Each ego starts on the right lane heading east and moves by a point-mass step (throttle and brake as
accelerations, steer as a yaw rate). Like any backend it only reports state; the env's referee
(``common.sim.referee``) judges it. A test stages what it needs: ``vehicle_ahead`` stands a car that far
ahead of the ego's start, in its lane, and ``red_light_ahead`` a red light's stop line across the lane;
``events[n]`` are events the world itself reports on the n-th step of an episode (1 for the first step),
as a simulator's own sensor would, beside the referee's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.state import Boxes, RouteProgress, Signal, Snapshot, StepEvents, StopLine
from common.vehicle import VehicleControl
from tests.sim.staged import boxes, ego_state, straight_road, straight_route

LANE_Y = -1.75
"""The right (eastbound) lane's centre [m]."""
STEP = 0.1
"""[s]."""
ROUTE_LENGTH = 2000.0
"""[m]: long enough that no test drives off the road's end; the road reaches 20 m beyond either end."""


class FakeEgo:
    """One ego of the fake town: its route and the distance it drove."""

    def __init__(self, world: FakeWorld) -> None:
        self._world = world
        self.route = straight_route(ROUTE_LENGTH, y=LANE_Y)
        self.distance_driven = 0.0
        self.state = ego_state(x=float(self.route.points[0, 0]), y=LANE_Y, gear=0)
        self.steps = 0

    @property
    def road_map(self):
        return self._world.road_map

    def place(self, x: float) -> Snapshot:
        self.state, self.steps, self.distance_driven = ego_state(x=x, y=LANE_Y, gear=0), 0, 0.0
        return self.snapshot(StepEvents())

    def drive(self, control: VehicleControl) -> Snapshot:
        ego = self.state
        speed = max(ego.speed + (3.0 * control.throttle - 8.0 * control.brake) * STEP, 0.0)
        yaw = ego.yaw + 0.5 * control.steer * speed * STEP
        x, y = ego.x + speed * math.cos(yaw) * STEP, ego.y + speed * math.sin(yaw) * STEP
        self.distance_driven += math.hypot(x - ego.x, y - ego.y)
        self.state = dataclasses.replace(ego, x=x, y=y, yaw=yaw, speed=speed, throttle=control.throttle,
                                         steer=control.steer, brake=control.brake, gear=int(speed > 0))
        self.steps += 1
        return self.snapshot(self._world.events.get(self.steps, StepEvents()))

    def snapshot(self, events: StepEvents) -> Snapshot:
        ego, start = self.state, float(self.route.points[0, 0])
        along = min(max(ego.x - start, 0.0), self.route.length)
        ahead = self._world.vehicle_ahead
        vehicles = boxes((start + ahead, LANE_Y, 0.0, 4.5, 1.8)) if ahead is not None else Boxes.empty()
        progress = RouteProgress(along, along / self.route.length, abs(ego.y - LANE_Y), ego.yaw)
        return Snapshot(self.steps * STEP, ego, vehicles, Boxes.empty(), self._signals(start), events, progress)

    def _signals(self, start: float) -> tuple[Signal, ...]:
        if self._world.red_light_ahead is None:
            return ()
        x = start + self._world.red_light_ahead
        lane = np.array([[x - 10.0, LANE_Y], [x, LANE_Y]])
        stop = StopLine.at_lane_end("east_0", lane, 3.5)
        ahead = x - self.state.x
        return (Signal("light", stop.line, "red", ahead > 0, ahead if ahead > 0 else math.inf, stop),)


class FakeWorld:
    """A straight road with scripted events; ``resets`` records each reset's (town, seed, vehicles,
    pedestrians, route) and ``closed`` counts closes."""

    def __init__(self, events: dict[int, StepEvents] | None = None, vehicle_ahead: float | None = None,
                 red_light_ahead: float | None = None) -> None:
        self.events = dict(events or {})
        self.vehicle_ahead = vehicle_ahead
        self.red_light_ahead = red_light_ahead
        self.road_map = None
        self._road_map = straight_road(ROUTE_LENGTH + 40.0)
        self.resets: list[tuple] = []
        self.closed = 0
        self._egos = [FakeEgo(self)]

    # the first ego's view, as the env of one ego reads it
    @property
    def route(self):
        return self._egos[0].route

    @property
    def distance_driven(self) -> float:
        return self._egos[0].distance_driven

    def reset(self, town, seed, vehicles=0, pedestrians=0, route=None) -> Snapshot:
        return self.reset_egos(town, seed, vehicles, pedestrians, [route])[0]

    def reset_egos(self, town, seed, vehicles=0, pedestrians=0, routes=(None,)) -> list[Snapshot]:
        self.resets.append((str(town), seed, vehicles, pedestrians, list(routes)))
        self.road_map = self._road_map
        while len(self._egos) < len(routes):
            self._egos.append(FakeEgo(self))
        start = float(self._egos[0].route.points[0, 0])
        return [ego.place(start + 30.0 * k) for k, ego in enumerate(self._egos[:len(routes)])]

    def step(self, control: VehicleControl) -> Snapshot:
        return self.step_egos([control])[0]

    def step_egos(self, controls: list[VehicleControl]) -> list[Snapshot]:
        if self.road_map is None:
            raise RuntimeError("step before reset")
        return [ego.drive(control) for ego, control in zip(self._egos, controls, strict=True)]

    def replace_ego(self, index: int) -> Snapshot:
        return self._egos[index].place(float(self._egos[index].route.points[0, 0]))

    def ego(self, index: int) -> FakeEgo:
        while len(self._egos) <= index:
            self._egos.append(FakeEgo(self))
        return self._egos[index]

    def close(self) -> None:
        self.closed += 1


def drive(env, action, steps: int) -> list[tuple]:
    """``steps`` env steps with one action; each step's (reward, terminated, truncated, info)."""
    return [env.step(np.asarray(action, np.float32))[1:] for _ in range(steps)]
