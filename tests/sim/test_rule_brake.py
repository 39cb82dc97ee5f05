"""The emergency-brake rule fires for boxes in the corridor ahead and only for those."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.rule_brake import RuleBrakeConfig, brake_action, emergency_brake_needed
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
