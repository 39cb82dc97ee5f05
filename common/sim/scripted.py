"""A hand-written driver for PlanRLEnv: follows the route at the reward's desired speed, in either mode.

Used to record demonstration videos (``planrl render --policy scripted``), to drive tests and the
benchmark, and as a sanity floor for learned policies. It reads the env's privileged state (snapshot,
route), as Roach's autopilot does, and aims for v* of the reward, so it slows for the same hazards.

- plan mode: a_lon from a proportional speed loop, a_lat = 0 (stay on the route line);
- control mode: the same speed loop as [-1, 1] accel, and pure-pursuit steering on the route.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.reward import desired_speed
from common.sim.state import Route, Snapshot
from common.vehicle import VehicleGeometry


@dataclasses.dataclass(frozen=True)
class ScriptedDriverConfig:
    """Gains of the scripted driver."""

    cruise_speed: float = 6.0
    """Speed aimed for on a free road [m/s] (the reward's v_max)."""
    speed_gain: float = 1.5
    """a_lon per m/s of speed error [1/s]; in control mode divided by ``full_accel``."""
    full_accel: float = 3.5
    """Acceleration that maps to accel = 1 in control mode [m/s²]."""
    lookahead_min: float = 4.0
    """Pure pursuit: shortest lookahead along the route [m]."""
    lookahead_time: float = 0.8
    """Pure pursuit: extra lookahead per m/s [s]."""


class ScriptedDriver:
    """``driver.act(snapshot, route, action_mode) -> action`` in the env's physical units."""

    def __init__(self, config: ScriptedDriverConfig = ScriptedDriverConfig(),
                 geometry: VehicleGeometry = VehicleGeometry()) -> None:
        self.config = config
        self.geometry = geometry
        self._route: Route | None = None
        self._arc = np.zeros(0)

    def act(self, snapshot: Snapshot, route: Route, action_mode: str) -> np.ndarray:
        cfg = self.config
        ego = snapshot.ego
        target = min(cfg.cruise_speed, desired_speed(snapshot))
        accel = float(np.clip(cfg.speed_gain * (target - ego.speed), -3.2, 3.5))
        if target < 0.05 and ego.speed < 0.5:
            accel = -3.2  # hold still instead of creeping into the hazard
        if action_mode == "plan":
            return np.array([accel, 0.0], np.float32)
        if route is not self._route:
            self._route, self._arc = route, route.arc_length
        lookahead = cfg.lookahead_min + cfg.lookahead_time * ego.speed
        along = snapshot.progress.distance_along + lookahead
        goal = np.array([np.interp(along, self._arc, route.points[:, i]) for i in range(2)])
        dx, dy = goal[0] - ego.x, goal[1] - ego.y
        # the goal in the frame of the rear axle, which pure pursuit steers about
        rear = self.geometry.wheelbase / 2
        forward = math.cos(ego.yaw) * dx + math.sin(ego.yaw) * dy + rear
        left = -math.sin(ego.yaw) * dx + math.cos(ego.yaw) * dy
        distance_sq = forward * forward + left * left
        curvature = 2.0 * left / max(distance_sq, 1e-6)
        steer_angle = math.atan(self.geometry.wheelbase * curvature)
        steer = float(np.clip(steer_angle / self.geometry.max_steer_angle, -1.0, 1.0))
        return np.array([np.clip(accel / cfg.full_accel, -1.0, 1.0), steer], np.float32)
