"""The emergency-brake rule fires for boxes in the corridor ahead and only for those."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.rule_brake import RuleBrakeConfig, brake_action, emergency_brake_needed
from common.sim.state import Route
from tests.sim.staged import boxes, ego_state, snapshot

CAR = (4.5, 1.9)
# ego front bumper at 2.445 m; corridor to 2.445 + 2.5 + 0.8 v ahead, half-width 1.045 + 0.3 = 1.345 m


@pytest.mark.parametrize(("x", "y", "yaw", "speed", "fires"), [
    (7.0, 0.0, 0.0, 0.0, True),      # rear bumper at 4.75 m: inside the 4.945 m corridor
    (7.5, 0.0, 0.0, 0.0, False),     # rear bumper at 5.25 m
    (7.5, 0.0, 0.0, 1.0, True),      # moving at 1 m/s: corridor to 5.745 m
    (5.0, 2.2, 0.0, 0.0, True),      # right side at 1.25 m: reaches the 1.345 m half-width
    (5.0, 2.4, 0.0, 0.0, False),     # right side at 1.45 m
    (-6.0, 0.0, 0.0, 0.0, False),    # behind
    (5.5, 3.0, math.pi / 2, 0.0, True),  # crossing, its nose 0.75 m from the ego's axis
])
def test_vehicle_corridor(x, y, yaw, speed, fires):
    scene = snapshot(ego_state(speed=speed), vehicles=boxes((x, y, yaw, *CAR)))
    assert emergency_brake_needed(scene) is fires


def test_rotated_ego_sees_the_same_corridor():
    theta = 2.0
    c, s = math.cos(theta), math.sin(theta)
    ahead = boxes((10.0 + 7.0 * c, -3.0 + 7.0 * s, theta, *CAR))
    scene = snapshot(ego_state(x=10.0, y=-3.0, yaw=theta), vehicles=ahead)
    assert emergency_brake_needed(scene)


def test_pedestrians_fire_unless_switched_off():
    scene = snapshot(pedestrians=boxes((4.0, 0.5, 0.0, 0.5, 0.5)))
    assert emergency_brake_needed(scene)
    assert not emergency_brake_needed(scene, config=RuleBrakeConfig(pedestrians=False))


def test_brake_action_keeps_the_lateral_command():
    low = np.array([-3.2, -3.5], np.float32)
    braked = brake_action(np.array([2.0, 1.5], np.float32), low)
    np.testing.assert_array_equal(braked, np.array([-3.2, 1.5], np.float32))
    assert braked.dtype == np.float32


def _left_bend(radius: float = 8.0) -> Route:
    """20 m straight east to the ego at the origin, then a quarter circle to the left, then north."""
    straight = np.stack([np.arange(-20.0, 0.0, 1.0), np.zeros(20)], axis=1)
    angles = np.linspace(0.0, math.pi / 2, 13)
    bend = np.stack([radius * np.sin(angles), radius * (1.0 - np.cos(angles))], axis=1)
    north = np.stack([np.full(20, radius), radius + np.arange(1.0, 21.0)], axis=1)
    return Route(points=np.concatenate([straight, bend, north]), lanes=())


def test_the_corridor_follows_the_route_through_a_bend():
    # corridor: 2.5 + 0.8 * 2 = 4.1 m from the bumper, along the bend to about 0.8 rad into it
    route = _left_bend()
    beside = boxes((7.0, -1.5, 0.0, *CAR))  # straight ahead of the ego, right of the way it turns
    scene = snapshot(ego_state(speed=2.0), vehicles=beside, distance_along=20.0)
    assert emergency_brake_needed(scene)  # without a route: the straight corridor
    assert not emergency_brake_needed(scene, route=route)
    angle = 0.7
    in_the_bend = boxes((8.0 * math.sin(angle), 8.0 * (1.0 - math.cos(angle)), angle, *CAR))
    assert emergency_brake_needed(snapshot(ego_state(speed=2.0), vehicles=in_the_bend, distance_along=20.0),
                                  route=route)
    far_on = boxes((8.0, 12.0, math.pi / 2, *CAR))  # on the route, beyond the corridor's end
    assert not emergency_brake_needed(snapshot(ego_state(speed=2.0), vehicles=far_on, distance_along=20.0),
                                      route=route)


def test_at_the_route_goal_the_corridor_is_straight_ahead():
    route = Route(points=np.stack([np.arange(-20.0, 0.5, 1.0), np.zeros(21)], axis=1), lanes=())
    ahead = boxes((7.0, 0.0, 0.0, *CAR))  # beyond the goal, in the straight corridor
    assert emergency_brake_needed(snapshot(vehicles=ahead, distance_along=20.0), route=route)
