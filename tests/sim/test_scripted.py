"""The scripted expert in staged scenes on a real SUMO town, in both action modes.

Each scene is one the expert must get right to be a sanity floor: a standing car ahead (plan mode can
brake at only 3.2 m/s², so it must see it early), a red light that turns green, a walker stepping across
its lane, a stop sign. Plan mode runs the env's own planner and tracker on the world's route.
"""

from __future__ import annotations

import dataclasses
import math

import libsumo
import numpy as np
import pytest

from common.control import TrajectoryTracker
from common.planning import PlannerConfig, ReferencePath, plan_trajectory
from common.sim.routes import LanePiece
from common.sim.scripted import ScriptedDriver
from common.sim.scripted_hazards import HazardConfig, Obstacle, RouteWindow, signal_obstacles, vehicle_obstacles
from common.sim.state import Route
from common.sim.referee import refereed
from common.sim.sumo.world import World, WorldConfig
from common.vehicle import VehicleControl, VehicleGeometry
from tests.sim.staged import boxes, ego_state, light, snapshot as staged_snapshot, straight_route

TOWN = "grid_two_lane"
MODES = ["plan", "control"]


@pytest.fixture
def world(town_cache):
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        yield world


class Executor:
    """Turns the expert's action into a VehicleControl as PlanRLEnv does in each mode."""

    def __init__(self, world: World, mode: str) -> None:
        self.world, self.mode = world, mode
        self.reference = ReferencePath.from_points(world.route.points)
        self.tracker = TrajectoryTracker(dt=world.config.step_length)
        self.hint: float | None = None

    def control(self, snapshot, action: np.ndarray) -> VehicleControl:
        if self.mode == "control":
            return VehicleControl(throttle=max(float(action[0]), 0.0), steer=float(action[1]),
                                  brake=max(-float(action[0]), 0.0))
        trajectory = plan_trajectory(self.reference, snapshot.ego, float(action[0]), float(action[1]),
                                     PlannerConfig(), self.hint)
        self.hint = float(trajectory.s[0])
        return self.tracker.control(snapshot.ego, trajectory)


def drive(world, snapshot, mode, steps, driver=None, before_step=None):
    driver = driver or ScriptedDriver()
    executor = Executor(world, mode)
    seen = [snapshot]
    for step in range(steps):
        if before_step is not None:
            before_step(step, snapshot)
        snapshot = world.step(executor.control(snapshot, driver.act(snapshot, world.route, mode)))
        seen.append(snapshot)
    return seen


def straight_lane_route(world, start=60.0, length=None):
    graph = world.lane_graph
    lane = max(graph.lanes, key=graph.lengths.get)
    end = graph.lengths[lane] if length is None else min(start + length, graph.lengths[lane])
    return graph.route([LanePiece(lane, start, end)]), lane


def park(world, lane: str, name: str, along: float) -> None:
    """A car standing on ``lane`` with its box centre ``along`` metres down the ego's route."""
    route = world.route
    arc = route.arc_length
    k = int(np.searchsorted(arc, along))
    point, after = route.points[k], route.points[k + 1]
    yaw = math.atan2(after[1] - point[1], after[0] - point[0])
    libsumo.route.add(f"{name}_route", [world.lane_graph.edge_of[lane]])
    libsumo.vehicle.add(name, f"{name}_route")
    front = point + 2.5 * np.array([math.cos(yaw), math.sin(yaw)])
    libsumo.vehicle.moveToXY(name, "", -1, front[0], front[1], 90 - math.degrees(yaw), keepRoute=2)
    libsumo.vehicle.setSpeed(name, 0.0)


def collided(seen) -> bool:
    return any(s.events.collided for s in seen)


@pytest.mark.parametrize("mode", MODES)
def test_stops_behind_a_standing_car_without_touching_it(world, mode):
    world.reset(TOWN, seed=0)
    route, lane = straight_lane_route(world)
    snapshot = world.reset(TOWN, seed=0, route=route)
    park(world, lane, "parked", 45.0)
    seen = drive(world, snapshot, mode, 250)
    assert not collided(seen)
    last = seen[-1]
    assert last.ego.speed < 0.1
    k = last.vehicles.ids.index("parked")
    gap = float(np.hypot(*(last.vehicles.xy[k] - [last.ego.x, last.ego.y]))) - (4.89 + 5.0) / 2
    assert 1.0 < gap < 6.0  # stands close behind it, not far back
    assert max(s.ego.speed for s in seen) > 5.0  # it drove there at speed


def through_a_stop_line(world, kind: str):
    """(TLS id, stop line, snapshot) of an episode whose route ends a long lane at a ``kind`` stop line
    ("light" or "stop_sign") 40 m ahead and goes on 30 m past it."""
    world.reset(TOWN, seed=0)
    graph = world.lane_graph
    tls, stop = next((tls, stop) for tls, stop in world.stop_lines()[kind] if graph.lengths[stop.lane] > 45)
    connection = graph.connections[stop.lane][0]
    length = graph.lengths[stop.lane]
    route = graph.route([LanePiece(stop.lane, length - 40.0, length),
                         LanePiece(connection.to_lane, 0.0, min(30.0, graph.lengths[connection.to_lane]))])
    return tls, stop, world.reset(TOWN, seed=0, route=route)


@pytest.mark.parametrize("mode", MODES)
def test_waits_at_a_red_light_and_goes_on_green(world, mode):
    tls, stop, snapshot = through_a_stop_line(world, "light")
    size = len(libsumo.trafficlight.getRedYellowGreenState(tls))

    def lights(step, _):
        libsumo.trafficlight.setRedYellowGreenState(tls, ("r" if step < 200 else "G") * size)

    seen = drive(world, snapshot, mode, 350, before_step=lights)
    red = seen[:200]
    assert not any(s.events.red_light for s in seen)
    assert red[-1].ego.speed < 0.1
    gap = stop.signed_distance(np.array([red[-1].ego.x, red[-1].ego.y])) - 4.89 / 2
    assert 0.0 < gap < 3.0  # waits at the line
    assert seen[-1].progress.distance_along > red[-1].progress.distance_along + 15.0  # and goes on green
    assert not collided(seen)


@pytest.mark.parametrize("mode", MODES)
def test_yields_to_a_walker_crossing_its_lane(world, mode):
    world.reset(TOWN, seed=0)
    route, _ = straight_lane_route(world, start=10.0)
    snapshot = world.reset(TOWN, seed=0, route=route)
    arc = route.arc_length
    k = int(np.searchsorted(arc, 45.0))
    spot, after = route.points[k], route.points[k + 1]
    heading = (after - spot) / np.linalg.norm(after - spot)
    left = np.array([-heading[1], heading[0]])
    start = spot - 4.0 * left  # on the kerb to the ego's right
    started: list[float] = []

    def walk(step, snapshot):
        # steps off when the ego is 20 m away at full speed, and crosses at 1.2 m/s
        if not started and snapshot.progress.distance_along > 25.0:
            started.append(snapshot.time)
        walked = 1.2 * (snapshot.time - started[0]) if started else 0.0
        world.hold_pedestrian("walker", *(start + min(walked, 12.0) * left))

    seen = drive(world, snapshot, mode, 300, before_step=walk)
    assert not collided(seen)
    assert min(s.ego.speed for s in seen if s.time > started[0]) < 2.0  # it slowed for the walker
    assert seen[-1].progress.distance_along > 60.0  # and went on once it had crossed


def test_stops_at_a_stop_sign_then_goes_on(world):
    _, _, snapshot = through_a_stop_line(world, "stop_sign")
    seen = drive(world, snapshot, "plan", 300)
    assert not any(s.events.stop_sign for s in seen)
    assert seen[-1].progress.completion > 0.9


# --- hazard geometry on staged snapshots (no simulator) ------------------------------------------

def test_route_window_projects_to_arc_length_and_signed_offset():
    route = straight_route()  # x from -200 to 200 along y = 0
    window = RouteWindow(route, route.arc_length, along=200.0, lookahead=30.0)
    s, d, yaw = window.project(np.array([[10.0, 1.5], [20.0, -2.0]]))
    np.testing.assert_allclose(s, [210.0, 220.0])
    np.testing.assert_allclose(d, [1.5, -2.0])
    np.testing.assert_allclose(yaw, 0.0)


def test_a_yellow_light_is_a_stop_only_while_the_ego_can_stop_comfortably():
    geometry, config = VehicleGeometry(), HazardConfig()
    far = staged_snapshot(ego_state(speed=6.0), signals=(light(30.0, "yellow"),))
    near = staged_snapshot(ego_state(speed=6.0), signals=(light(5.0, "yellow"),))
    assert signal_obstacles(far, geometry, config) == [Obstacle(30.0 - geometry.length / 2, 0.0, "light")]
    assert signal_obstacles(near, geometry, config) == []
    red = staged_snapshot(ego_state(speed=6.0), signals=(light(5.0, "red"),))
    assert signal_obstacles(red, geometry, config)[0].kind == "light"


def left_turn_route() -> Route:
    """East along y = 0 to x = 10, a junction lane turning left on a radius of 8 m, then north at x = 18."""
    east = np.stack([np.arange(-50.0, 10.0, 1.0), np.zeros(60)], axis=1)
    angles = np.linspace(0.0, math.pi / 2, 13)
    turn = np.stack([10.0 + 8.0 * np.sin(angles), 8.0 - 8.0 * np.cos(angles)], axis=1)
    north = np.stack([np.full(52, 18.0), np.arange(9.0, 61.0, 1.0)], axis=1)
    points = np.concatenate([east, turn, north])
    arc = Route(points, ("approach_0",)).arc_length
    return Route(points, ("approach_0", ":junction_0_0", "exit_0"), (60.0, 60.0 + 4 * math.pi, float(arc[-1])))


def test_a_left_turn_waits_for_oncoming_traffic_that_has_the_right_of_way():
    # Oncoming at 9 m/s, 33 m from where it crosses the turn: 3.7 s away, beyond a crossing car's 3 s.
    route, geometry, config = left_turn_route(), VehicleGeometry(), HazardConfig()
    scene = staged_snapshot(ego_state(x=0.0, speed=5.0), vehicles=boxes((50.0, 3.5, math.pi, 4.5, 1.8, 9.0)),
                            distance_along=50.0)
    window = RouteWindow(route, route.arc_length, 50.0, config.lookahead)
    assert vehicle_obstacles(scene, window, geometry, config) == []
    (obstacle,) = vehicle_obstacles(scene, window, geometry, config, junctions=[(60.0, 60.0 + 4 * math.pi)])
    assert obstacle.kind == "junction" and 10.0 < obstacle.gap < 20.0
    # Driving straight on, the same oncoming car passes in its own lane.
    straight = straight_route()
    window = RouteWindow(straight, straight.arc_length, 200.0, config.lookahead)
    scene = dataclasses.replace(scene, progress=dataclasses.replace(scene.progress, distance_along=200.0))
    assert vehicle_obstacles(scene, window, geometry, config, junctions=[(210.0, 222.0)]) == []


def test_rejects_an_unknown_action_mode():
    with pytest.raises(ValueError, match="action_mode"):
        ScriptedDriver().act(staged_snapshot(), straight_route(), "teleport")


def test_the_expert_keeps_to_a_speed_limit_under_its_cruise_speed_and_slows_before_it():
    # 400 m east: the first 200 m at 11.18 m/s (25 mph), then 3 m/s; the ego at x = -150 (50 m along).
    points = straight_route().points
    route = dataclasses.replace(straight_route(), lanes=("fast_0", "slow_0"), lane_ends=(200.0, 400.0),
                                speed_limits=(11.18, 3.0))
    driver = ScriptedDriver()

    def accel_at(x: float, speed: float) -> float:
        scene = staged_snapshot(ego_state(x=x, speed=speed), distance_along=x - points[0, 0])
        return float(driver.act(scene, route, "plan")[0])

    assert accel_at(-150.0, 6.0) == pytest.approx(0.0, abs=0.05)  # cruise: v_max binds under 25 mph
    assert accel_at(60.0, 3.0) == pytest.approx(0.0, abs=0.05)  # 10 m into the 3 m/s lane: at its limit
    assert accel_at(60.0, 6.0) < -1.0
    assert accel_at(-20.0, 6.0) == pytest.approx(0.0, abs=0.05)  # 20 m before it: no need to brake yet
    assert accel_at(-5.0, 6.0) < 0.0  # 5 m before: braking at its comfortable rate to reach 3 m/s there
