"""A hand-written driver for PlanRLEnv: follows the route at the reward's desired speed, in either mode.

Used to record demonstration videos (``planrl render --policy scripted``), to drive tests and the
benchmark, and as a sanity floor for learned policies. It reads the env's privileged state (snapshot,
route), as Roach's autopilot does, and stops for the hazards of the reward's desired speed, braking
smoothly so that it stands at their stop distances (d0).

- plan mode: a_lon from a proportional speed loop, a_lat = 0 (stay on the route line);
- control mode: the same speed loop as [-1, 1] accel, and pure-pursuit steering on the route.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.reward import (
    RewardConfig,
    hazard_light_distance,
    hazard_pedestrian_distance,
    hazard_stop_sign_distance,
    hazard_vehicle_distance,
)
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
    lookahead_min: float = 3.0
    """Pure pursuit: shortest lookahead along the route [m]."""
    lookahead_time: float = 0.4
    """Pure pursuit: extra lookahead per m/s [s]."""
    lateral_accel: float = 2.0
    """Curves ahead cap the speed at sqrt(lateral_accel / curvature) [m/s²]."""
    curve_preview: float = 15.0
    """How far ahead along the route curves are looked for [m]."""
    brake_decel: float = 2.5
    """Deceleration planned towards a hazard's stop distance [m/s²]."""


class ScriptedDriver:
    """``driver.act(snapshot, route, action_mode) -> action`` in the env's physical units."""

    def __init__(self, config: ScriptedDriverConfig = ScriptedDriverConfig(),
                 geometry: VehicleGeometry = VehicleGeometry(), hazards: RewardConfig = RewardConfig()) -> None:
        self.config = config
        self.geometry = geometry
        self.hazards = hazards
        self._route: Route | None = None
        self._arc = np.zeros(0)

    def act(self, snapshot: Snapshot, route: Route, action_mode: str) -> np.ndarray:
        cfg = self.config
        ego = snapshot.ego
        if route is not self._route:
            self._route, self._arc = route, route.arc_length
        along = snapshot.progress.distance_along
        target = min(cfg.cruise_speed, self._stopping_speed(snapshot), self._curve_speed(along))
        accel = float(np.clip(cfg.speed_gain * (target - ego.speed), -3.2, 3.5))
        if target < 0.05 and ego.speed < 0.5:
            accel = -3.2  # hold still instead of creeping into the hazard
        if action_mode == "plan":
            return np.array([accel, 0.0], np.float32)
        goal = self._point_at(along + cfg.lookahead_min + cfg.lookahead_time * ego.speed)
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

    def _stopping_speed(self, snapshot: Snapshot) -> float:
        """The speed from which braking at ``brake_decel`` stops at the nearest hazard's d0."""
        h, ego = self.hazards, snapshot.ego
        gaps = [
            (hazard_vehicle_distance(ego, snapshot.vehicles, h), h.vehicle_stop_distance),
            (hazard_pedestrian_distance(ego, snapshot.pedestrians, h), h.pedestrian_stop_distance),
            (hazard_light_distance(snapshot, h), h.light_stop_distance),
            (hazard_stop_sign_distance(snapshot), h.stop_sign_stop_distance),
        ]
        gap = min((distance - stop for distance, stop in gaps if distance is not None), default=math.inf)
        return math.sqrt(2.0 * self.config.brake_decel * max(gap, 0.0))

    def _point_at(self, along: float) -> np.ndarray:
        return np.array([np.interp(along, self._arc, self._route.points[:, i]) for i in range(2)])

    def _curve_speed(self, along: float) -> float:
        """The speed that keeps the lateral acceleration in the sharpest curve ahead under the limit."""
        cfg = self.config
        spacing = 1.5
        stations = np.arange(along, min(along + cfg.curve_preview, float(self._arc[-1])), spacing)
        if len(stations) < 3:
            return cfg.cruise_speed  # the route ends here
        samples = np.stack([self._point_at(station) for station in stations])
        heading = np.unwrap(np.arctan2(*np.diff(samples, axis=0).T[::-1]))
        curvature = float(np.abs(np.diff(heading)).max()) / spacing
        return float(math.sqrt(cfg.lateral_accel / max(curvature, 1e-6)))
