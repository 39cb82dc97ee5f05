"""Fixtures for the world tests: one town cache per session, a route follower to drive the ego."""

from __future__ import annotations


import numpy as np
import pytest

from common.control.pursuit import pursuit_angle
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
    target = (float(np.interp(lookahead, arc, route.points[:, 0])), float(np.interp(lookahead, arc, route.points[:, 1])))
    steer_angle = pursuit_angle(ego, target, geometry)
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
