"""Pure pursuit about the rear axle: the road-wheel angle that puts the car on the circle through a
goal point, for drivers that follow a route rather than a planned trajectory (the scripted driver in
control mode, staged test scenes). The trajectory tracker (pid.py) pursues from the box centre and
adds feedback on the curvature error, since it must follow a planned path exactly.
"""

from __future__ import annotations

import math

from common.vehicle import EgoState, VehicleGeometry


def pursuit_angle(ego: EgoState, goal: tuple[float, float], geometry: VehicleGeometry) -> float:
    """Road-wheel angle [rad] (left positive, not clipped) toward ``goal`` (x, y) [m]."""
    dx, dy = goal[0] - ego.x, goal[1] - ego.y
    rear = geometry.wheelbase / 2  # the state is the box centre; the rear axle lies half a wheelbase behind
    forward = math.cos(ego.yaw) * dx + math.sin(ego.yaw) * dy + rear
    left = -math.sin(ego.yaw) * dx + math.cos(ego.yaw) * dy
    curvature = 2.0 * left / max(forward * forward + left * left, 1e-6)
    return math.atan(geometry.wheelbase * curvature)
