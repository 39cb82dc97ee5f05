"""The privileged rule-based expert for PlanRLEnv (the "Autopilot" row), in either action mode.

It reads the world's ground truth, as CARLA's Autopilot tuned by Roach does (``shared/notes/autopilot.md``):
the hazards on its route (``common.sim.scripted_hazards``: leaders, crossing vehicles, walkers, lights,
stop signs), the route's curves, and a cruise speed (the reward's v_max). Where the Autopilot brakes fully
on a 9.5 m hazard, this expert keeps a time gap to the nearest obstacle with the Intelligent Driver
Model's braking term, which holds the deceleration near a comfortable ``comfort_decel`` when obstacles
are seen far enough ahead, so that it also stops in plan mode, whose a_lon cannot go below −3.2 m/s².

- plan mode: [a_lon, a_lat = 0] (stay on the route line; the Frenet planner and PID do the rest);
- control mode: the same acceleration mapped to throttle (÷ ``full_accel``) or brake (÷ ``full_brake``),
  full brake when a collision is imminent, and pure-pursuit steering on the route.

``driver.act(snapshot, route, action_mode)``; ``driver.reason`` names what it slowed for on the last step.
"""

from __future__ import annotations

import bisect
import dataclasses
import math

import numpy as np

from common.control.pursuit import pursuit_angle
from common.sim.rule_brake import RuleBrakeConfig, emergency_brake_needed
from common.sim.scripted_hazards import (
    HazardConfig,
    Obstacle,
    RouteWindow,
    signal_obstacles,
    vehicle_obstacles,
    walker_obstacles,
)
from common.sim.state import Route, Snapshot
from common.vehicle import VehicleGeometry

_PLAN_ACCEL = (-3.2, 3.5)
"""Plan mode's a_lon range [m/s²] (PlannerConfig.accel_lon_range)."""


@dataclasses.dataclass(frozen=True)
class ScriptedDriverConfig:
    """Gains of the scripted expert."""

    cruise_speed: float = 6.0
    """Speed aimed for on a free road [m/s] (the reward's v_max)."""
    speed_gain: float = 1.5
    """Acceleration per m/s of speed error toward the free-road target [1/s]."""
    max_accel: float = 2.0
    """Acceleration on a free road, the IDM's a [m/s²]."""
    comfort_decel: float = 2.0
    """The IDM's comfortable deceleration b [m/s²]: well inside plan mode's 3.2."""
    time_gap: float = 1.2
    """Time gap kept to a leader, the IDM's T [s]."""
    vehicle_standstill: float = 2.5
    """Gap kept to a standing vehicle, bumper to bumper, the IDM's s0 [m]."""
    walker_standstill: float = 3.0
    """Gap kept to a walker in the corridor [m]."""
    line_standstill: float = 0.8
    """Gap kept between the front bumper and a stop line [m]."""
    hold_gap: float = 0.4
    """Within this of its standstill gap and nearly stopped, the expert holds the brake [m]."""
    emergency_decel: float = 4.5
    """Control mode brakes fully when stopping short of an obstacle needs more than this [m/s²]."""
    full_accel: float = 3.5
    """Acceleration at throttle 1 in control mode [m/s²] (the ego model's)."""
    full_brake: float = 8.0
    """Deceleration at brake 1 in control mode [m/s²] (the ego model's)."""
    lookahead_min: float = 3.0
    """Pure pursuit: shortest lookahead along the route [m]."""
    lookahead_time: float = 0.4
    """Pure pursuit: extra lookahead per m/s [s]."""
    lateral_accel: float = 2.0
    """Curves cap the speed at sqrt(lateral_accel / curvature) [m/s²]."""
    curve_preview: float = 25.0
    """How far ahead along the route curves are looked for [m]."""
    hazards: HazardConfig = HazardConfig()


class ScriptedDriver:
    """``driver.act(snapshot, route, action_mode) -> action`` in the env's physical units."""

    def __init__(self, config: ScriptedDriverConfig = ScriptedDriverConfig(),
                 geometry: VehicleGeometry = VehicleGeometry()) -> None:
        self.config = config
        self.geometry = geometry
        self.reason = ""
        """What limited the speed on the last step: "cruise", "route" (a curve or the map's speed limit ahead)
        or an Obstacle kind."""
        self._route: Route | None = None
        self._arc = np.zeros(0)
        self._route_limit = np.zeros(0)
        self._speeds: dict[str, float] = {}
        self._speeds_time = -math.inf
        self._accel: dict[str, float] = {}
        self._walkers: dict[str, np.ndarray] = {}

    def act(self, snapshot: Snapshot, route: Route, action_mode: str) -> np.ndarray:
        if action_mode not in ("plan", "control"):
            raise ValueError(f"action_mode must be 'plan' or 'control', got {action_mode!r}")
        if route is not self._route:
            self._set_route(route)
        accel, emergency = self._acceleration(snapshot)
        if action_mode == "plan":
            return np.array([np.clip(accel, *_PLAN_ACCEL), self._lateral_target(snapshot, accel)], np.float32)
        if emergency:
            pedal = -1.0
        elif accel >= 0:
            pedal = min(accel / self.config.full_accel, 1.0)
        else:
            pedal = max(accel / self.config.full_brake, -1.0)
        return np.array([pedal, self._steer(snapshot)], np.float32)

    # --- longitudinal ---------------------------------------------------------------------------

    def _acceleration(self, snapshot: Snapshot) -> tuple[float, bool]:
        """(acceleration [m/s²], whether control mode should brake fully)."""
        cfg, ego = self.config, snapshot.ego
        along = snapshot.progress.distance_along
        speed = max(ego.speed, 0.0)
        target, self.reason = self._free_speed(along)
        accel = cfg.speed_gain * (target - speed)
        if target > speed:
            accel = min(accel, cfg.max_accel)
        emergency = False
        window = RouteWindow(self._route, self._arc, along, cfg.hazards.lookahead)
        walkers = self._walker_motion(snapshot)
        self._update_accel(snapshot)
        junctions = self._junctions_ahead(along, cfg.hazards.lookahead)
        vehicles = vehicle_obstacles(snapshot, window, self.geometry, cfg.hazards, self._accel, True, junctions)
        if self._in_junction(along + self.geometry.length / 2):
            # Inside a junction the expert clears it rather than brake hard there for traffic that might
            # come; it still waits for traffic it can stop comfortably before (it stood at the entry).
            stopping = speed * speed / (2 * cfg.comfort_decel) + cfg.vehicle_standstill
            vehicles = [obstacle for obstacle in vehicles
                        if obstacle.kind not in ("crossing", "junction") or obstacle.gap > stopping]
        obstacles = (vehicles + walker_obstacles(walkers, window, self.geometry, cfg.hazards)
                     + signal_obstacles(snapshot, self.geometry, cfg.hazards))
        # stop with the centre just past the route's end, where the route counts as completed
        remaining = self._arc[-1] + 1.0 - along
        if remaining < cfg.hazards.lookahead:
            obstacles.append(Obstacle(max(remaining, 0.0), 0.0, "route_end"))
        for obstacle in obstacles:
            standstill = self._standstill(obstacle)
            follow = self._follow_accel(speed, obstacle, standstill)
            if follow < accel:
                accel, self.reason = follow, obstacle.kind
            room = obstacle.gap - standstill
            if room < cfg.hold_gap and speed < 0.5 and obstacle.speed < 0.5:
                accel, self.reason = -cfg.full_brake, obstacle.kind  # stand still, do not creep in
            closing = speed - max(obstacle.speed, 0.0)
            if closing > 0 and closing * closing > 2 * cfg.emergency_decel * max(obstacle.gap - 0.5, 0.01):
                emergency = True
        if speed > 1.0 and emergency_brake_needed(snapshot, self.geometry, RuleBrakeConfig(min_gap=1.5, time_gap=0.5)):
            accel, emergency, self.reason = -cfg.full_brake, True, "last_resort"
        return accel, emergency

    def _walker_motion(self, snapshot: Snapshot) -> Snapshot:
        """The snapshot with each walker's heading and speed taken from how it moved since the previous
        call, where it did: a walker placed by hand, or one SUMO moves sideways, reports neither."""
        walkers = snapshot.pedestrians
        dt = snapshot.time - self._speeds_time
        previous, self._walkers = self._walkers, dict(zip(walkers.ids, walkers.xy.copy()))
        if len(walkers) == 0 or not 0 < dt < 1.0:
            return snapshot
        yaw, speed = walkers.yaw.copy(), walkers.speed.copy()
        for k, walker in enumerate(walkers.ids):
            if walker in previous:
                motion = (walkers.xy[k] - previous[walker]) / dt
                moved = float(np.hypot(*motion))
                if moved > 0.2:
                    yaw[k], speed[k] = math.atan2(motion[1], motion[0]), moved
                else:
                    speed[k] = 0.0
        return dataclasses.replace(snapshot, pedestrians=dataclasses.replace(walkers, yaw=yaw, speed=speed))

    def _update_accel(self, snapshot: Snapshot) -> None:
        """Each vehicle's acceleration from its speed on the previous call."""
        vehicles = snapshot.vehicles
        dt = snapshot.time - self._speeds_time
        speeds = dict(zip(vehicles.ids, vehicles.speed.tolist()))
        if 0 < dt < 1.0:
            self._accel = {agent: (speed - self._speeds[agent]) / dt
                           for agent, speed in speeds.items() if agent in self._speeds}
        else:
            self._accel = {}
        self._speeds, self._speeds_time = speeds, snapshot.time

    def _in_junction(self, arc: float) -> bool:
        """Whether the route at arc length ``arc`` runs on a junction's internal lane."""
        ends = self._route.lane_ends
        if not ends:
            return False
        k = bisect.bisect_left(ends, arc)
        return k < len(ends) and self._route.lanes[k].startswith(":")

    def _junctions_ahead(self, along: float, lookahead: float) -> list[tuple[float, float]]:
        """(start, end) arc lengths of the route's junction lanes within ``lookahead`` ahead."""
        ends, spans = self._route.lane_ends, []
        for k in range(bisect.bisect_left(ends, along), len(ends)):
            start = ends[k - 1] if k else 0.0
            if start > along + lookahead:
                break
            if self._route.lanes[k].startswith(":"):
                spans.append((start, ends[k]))
        return spans

    def _standstill(self, obstacle: Obstacle) -> float:
        cfg = self.config
        if obstacle.kind == "route_end":
            return 0.0
        if obstacle.kind in ("light", "stop_sign"):
            return cfg.line_standstill
        if obstacle.kind == "walker":
            return cfg.walker_standstill
        return cfg.vehicle_standstill

    def _follow_accel(self, speed: float, obstacle: Obstacle, standstill: float) -> float:
        """The IDM's acceleration toward ``obstacle`` with the free-road term left out (min() adds it)."""
        cfg = self.config
        closing = speed - obstacle.speed
        desired = standstill + max(0.0, speed * cfg.time_gap
                                   + speed * closing / (2 * math.sqrt(cfg.max_accel * cfg.comfort_decel)))
        gap = max(obstacle.gap, 0.1)
        return cfg.max_accel * (1.0 - (desired / gap) ** 2)

    def _free_speed(self, along: float) -> tuple[float, str]:
        """The cruise speed, lowered so that braking at ``comfort_decel`` makes each curve and speed limit ahead."""
        cfg = self.config
        arc = self._arc
        ahead = (arc >= along) & (arc <= along + cfg.curve_preview)
        if ahead.any():
            reachable = np.sqrt(self._route_limit[ahead] ** 2 + 2 * cfg.comfort_decel * (arc[ahead] - along))
            curve = float(reachable.min())
            if curve < cfg.cruise_speed:
                return curve, "route"
        return cfg.cruise_speed, "cruise"

    def _set_route(self, route: Route) -> None:
        """Cache the arc length and the speed each route point allows: its curvature's and the map's limit."""
        self._route, self._arc = route, route.arc_length
        points = route.points
        if len(points) < 5:
            self._route_limit = np.full(len(points), self.config.cruise_speed)
            return
        heading = np.unwrap(np.arctan2(*np.diff(points, axis=0).T[::-1]))
        step = np.maximum(np.diff(self._arc), 1e-6)
        # heading change over about 3 m either side, per metre: robust to the 1 m point jitter
        span = 3
        padded = np.concatenate([np.full(span, heading[0]), heading, np.full(span, heading[-1])])
        change = np.abs(padded[2 * span:] - padded[:-2 * span])
        length = np.convolve(np.concatenate([np.full(span, step[0]), step, np.full(span, step[-1])]),
                             np.ones(2 * span), "valid")[: len(change)]
        curvature = change / np.maximum(length, 1e-6)
        limit = np.sqrt(self.config.lateral_accel / np.maximum(curvature, 1e-6))
        mapped = np.array([route.speed_limit_at(s) for s in self._arc])
        self._route_limit = np.minimum(np.concatenate([limit, limit[-1:]]), mapped)

    # --- lateral ---------------------------------------------------------------------------------

    def _lateral_target(self, snapshot: Snapshot, accel: float) -> float:
        """Plan mode's a_lat: the route line, except when stopping at low speed. The planned speed counts the
        lateral motion too, so a plan that still steers back to the line while it stops keeps the tracker
        creeping forward: there the offset is held where it is."""
        ego = snapshot.ego
        if accel >= 0 or ego.speed > 1.5:
            return 0.0
        window = RouteWindow(self._route, self._arc, snapshot.progress.distance_along, 5.0)
        _, offset, _ = window.project(np.array([[ego.x, ego.y]]))
        return float(np.clip(offset[0], -3.5, 3.5))

    def _steer(self, snapshot: Snapshot) -> float:
        """Control mode: pure pursuit of the route point a speed-dependent distance ahead."""
        cfg, ego = self.config, snapshot.ego
        along = snapshot.progress.distance_along + cfg.lookahead_min + cfg.lookahead_time * ego.speed
        goal = (float(np.interp(along, self._arc, self._route.points[:, 0])),
                float(np.interp(along, self._arc, self._route.points[:, 1])))
        return float(np.clip(pursuit_angle(ego, goal, self.geometry) / self.geometry.max_steer_angle, -1.0, 1.0))
