"""Fixtures for the world tests: one town cache per session, a route follower to drive the ego."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.state import Route, Snapshot
from common.vehicle import VehicleControl, VehicleGeometry


@pytest.fixture(scope="session")
def town_cache(tmp_path_factory) -> str:
    """A fresh town cache shared by all world tests, so every town is generated once per session."""
    return str(tmp_path_factory.mktemp("towns"))


def follow(snapshot: Snapshot, route: Route, target_speed: float, geometry: VehicleGeometry = VehicleGeometry()) -> VehicleControl:
    """Pure pursuit along ``route`` at ``target_speed`` [m/s]: a plain driver for staged scenarios."""
    ego = snapshot.ego
    arc = route.arc_length
    lookahead = snapshot.progress.distance_along + max(5.0, 0.8 * ego.speed)
    target = np.array([np.interp(lookahead, arc, route.points[:, 0]), np.interp(lookahead, arc, route.points[:, 1])])
    # from the rear axle, as pure pursuit wants
    rear = np.array([ego.x, ego.y]) - geometry.wheelbase / 2 * np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
    offset = target - rear
    alpha = math.atan2(offset[1], offset[0]) - ego.yaw
    distance = max(float(np.linalg.norm(offset)), 1e-3)
    steer_angle = math.atan2(2 * geometry.wheelbase * math.sin(alpha), distance)
    error = target_speed - ego.speed
    return VehicleControl(
        throttle=float(np.clip(0.4 * error, 0.0, 1.0)),
        steer=float(np.clip(steer_angle / geometry.max_steer_angle, -1.0, 1.0)),
        brake=float(np.clip(-0.5 * error, 0.0, 1.0)) if target_speed > 0.05 else 1.0,
    )


@pytest.fixture(scope="session")
def follower():
    """The route follower above, as a fixture so test modules need not import conftest."""
    return follow
