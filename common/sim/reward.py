"""The dense driving reward of PlanRL (paper §III-B, eqs. 1-6), with Roach's desired-speed rules.

    R = R_spd + R_pos + R_rot + R_act + R_term
    R_spd  = 1 - |v - v*| / v_max                        v: planar speed, v_max = 6 m/s
    R_pos  = -1/2 |e_perp|                               lateral distance to the route [m]
    R_rot  = -|delta psi|                                heading error to the route [rad]
    R_act  = -0.1 if |steer_t - steer_{t-1}| > 0.01
    R_term = -1 - v  on collision, red light, stop sign;  -1 on route deviation, blockage

v* = min(v_max, v_limit, v_vehicle, v_pedestrian, v_light, v_stop), v_limit the map's speed limit at the
ego's place on its route, each hazard giving
v_max * clip(d - d0, 0, ramp) / ramp at distance d (``roach_facts.md`` §2). The hazard selection follows
Roach: the nearest vehicle ahead in a 45° cone within 9.5 m that is not oncoming; the nearest pedestrian
on the road ahead in a cone that narrows with distance; a red or yellow light, or an owed stop sign, on the
ego's route.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.state import Boxes, EgoState, Snapshot, TerminalEvent

_SPEED_PENALISED: frozenset[str] = frozenset({"collision", "red_light", "stop_sign"})


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward weights and Roach's hazard rules (paper eqs. 2-6, ``roach_facts.md`` §2)."""

    max_speed: float = 6.0
    """v_max: the desired speed with no hazard, and the speed term's scale [m/s]."""
    speed_ramp: float = 5.0
    """Distance beyond d0 over which the desired speed rises from 0 to v_max [m]."""
    vehicle_stop_distance: float = 8.0
    """d0 for a hazard vehicle [m]."""
    pedestrian_stop_distance: float = 6.0
    """d0 for a hazard pedestrian [m]."""
    light_stop_distance: float = 5.0
    """d0 for a red or yellow light [m]."""
    stop_sign_stop_distance: float = 5.0
    """d0 for a stop sign still owed [m]."""
    candidate_range: float = 15.0
    """Only agents this close are considered as hazards [m]."""
    candidate_count: int = 10
    """At most this many nearest agents are considered."""
    hazard_range: float = 9.5
    """A hazard vehicle or pedestrian is at most this far [m]."""
    vehicle_cone: float = math.radians(45.0)
    """Half-angle of the cone ahead in which a vehicle is a hazard [rad]."""
    oncoming_angle: float = math.radians(150.0)
    """A vehicle whose heading differs from the ego's by more than this is oncoming, not a hazard [rad]."""
    pedestrian_cone_scale: float = math.radians(162.0)
    """Pedestrian cone half-angle is this / (clip(d, 1.5, 10.5) + 0.3 m) [rad·m]: ~90° at 1.5 m, ~15° at 10.5 m."""
    light_range: float = 18.0
    """A light farther than this along the route does not lower the desired speed [m]."""
    position_weight: float = 0.5
    """Factor on the lateral distance in R_pos [1/m]."""
    steer_change_threshold: float = 0.01
    """Steer command change that counts as a jerk for R_act."""
    steer_change_penalty: float = 0.1
    """R_act when the steer command jerks."""
    terminal_penalty: float = 1.0
    """Base of R_term on every terminating event."""

    def __post_init__(self) -> None:
        positive = ("max_speed", "speed_ramp", "candidate_range", "hazard_range", "light_range")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"RewardConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("vehicle_stop_distance", "pedestrian_stop_distance", "light_stop_distance",
                     "stop_sign_stop_distance", "position_weight", "steer_change_threshold",
                     "steer_change_penalty", "terminal_penalty"):
            if getattr(self, name) < 0:
                raise ValueError(f"RewardConfig.{name} must not be negative, got {getattr(self, name)}")
        if self.candidate_count < 1:
            raise ValueError(f"RewardConfig.candidate_count must be at least 1, got {self.candidate_count}")


@dataclasses.dataclass(frozen=True)
class RewardTerms:
    """The five terms of one step's reward, and the desired speed behind the first."""

    speed: float
    position: float
    rotation: float
    action: float
    terminal: float
    desired_speed: float
    """v* [m/s]."""

    @property
    def total(self) -> float:
        return self.speed + self.position + self.rotation + self.action + self.terminal

    def as_dict(self) -> dict[str, float]:
        """The terms by name, plus ``total`` (keys: ``REWARD_KEYS``)."""
        return {**dataclasses.asdict(self), "total": self.total}


REWARD_KEYS = (*(field.name for field in dataclasses.fields(RewardTerms)), "total")
"""Keys of ``RewardTerms.as_dict()``."""


def planar_speed(ego: EgoState) -> float:
    """Speed over ground, longitudinal and lateral together [m/s]."""
    return math.hypot(ego.speed, ego.lateral_speed)


def _ego_frame(boxes: Boxes, ego: EgoState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances [m], bearings from the ego's heading [rad] and heading differences [rad], all wrapped."""
    dx = boxes.xy[:, 0] - ego.x
    dy = boxes.xy[:, 1] - ego.y
    distance = np.hypot(dx, dy)
    bearing = np.arctan2(dy, dx) - ego.yaw
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    heading = (boxes.yaw - ego.yaw + np.pi) % (2 * np.pi) - np.pi
    return distance, bearing, heading


def _nearest_candidates(distance: np.ndarray, config: RewardConfig) -> np.ndarray:
    order = np.argsort(distance, kind="stable")[: config.candidate_count]
    return order[distance[order] <= config.candidate_range]


def hazard_vehicle_distance(ego: EgoState, vehicles: Boxes, config: RewardConfig = RewardConfig()) -> float | None:
    """Distance to the nearest vehicle ahead that the ego must slow for (Roach), or None."""
    if len(vehicles) == 0:
        return None
    distance, bearing, heading = _ego_frame(vehicles, ego)
    for index in _nearest_candidates(distance, config):
        if (abs(heading[index]) <= config.oncoming_angle and distance[index] <= config.hazard_range
                and abs(bearing[index]) <= config.vehicle_cone):
            return float(distance[index])
    return None


def hazard_pedestrian_distance(ego: EgoState, pedestrians: Boxes,
                               config: RewardConfig = RewardConfig()) -> float | None:
    """Distance to the nearest pedestrian on the road ahead (Roach), or None; sidewalk walkers are ignored."""
    if len(pedestrians) == 0:
        return None
    distance, bearing, _ = _ego_frame(pedestrians, ego)
    on_road = pedestrians.on_road if pedestrians.on_road is not None else np.ones(len(pedestrians), bool)
    for index in _nearest_candidates(distance, config):
        if not on_road[index] or distance[index] > config.hazard_range:
            continue
        cone = config.pedestrian_cone_scale / (float(np.clip(distance[index], 1.5, 10.5)) + 0.3)
        if abs(bearing[index]) <= cone:
            return float(distance[index])
    return None


def hazard_light_distance(snapshot: Snapshot, config: RewardConfig = RewardConfig()) -> float | None:
    """Distance along the route to the nearest red or yellow light on it within range, or None."""
    distances = [s.distance for s in snapshot.signals
                 if s.kind == "light" and s.affects_ego and s.state in ("red", "yellow")
                 and s.distance <= config.light_range]
    return min(distances) if distances else None


def hazard_stop_sign_distance(snapshot: Snapshot) -> float | None:
    """Distance along the route to the nearest stop sign the ego still owes a stop at, or None."""
    distances = [s.distance for s in snapshot.signals
                 if s.kind == "stop_sign" and s.affects_ego and s.state == "stop" and math.isfinite(s.distance)]
    return min(distances) if distances else None


def _ramp(distance: float | None, stop_distance: float, config: RewardConfig) -> float:
    if distance is None:
        return config.max_speed
    return config.max_speed * min(max(distance - stop_distance, 0.0), config.speed_ramp) / config.speed_ramp


def desired_speed(snapshot: Snapshot, config: RewardConfig = RewardConfig()) -> float:
    """v*: v_max, or the map's speed limit where lower, lowered by the nearest hazard of each kind (Roach's
    rules) [m/s]."""
    ego = snapshot.ego
    return min(
        config.max_speed,
        snapshot.progress.speed_limit,
        _ramp(hazard_vehicle_distance(ego, snapshot.vehicles, config), config.vehicle_stop_distance, config),
        _ramp(hazard_pedestrian_distance(ego, snapshot.pedestrians, config), config.pedestrian_stop_distance,
              config),
        _ramp(hazard_light_distance(snapshot, config), config.light_stop_distance, config),
        _ramp(hazard_stop_sign_distance(snapshot), config.stop_sign_stop_distance, config),
    )


def asks_to_wait(snapshot: Snapshot, config: RewardConfig = RewardConfig()) -> bool:
    """A light, an owed stop sign, a vehicle or a pedestrian lowers v* below the road's own speed: what
    the rules' idle blockage (``RulesConfig.idle_time``) lets an ego stand for."""
    return desired_speed(snapshot, config) < min(config.max_speed, snapshot.progress.speed_limit) - 1e-9


def terminal_reward(event: TerminalEvent | None, speed: float, config: RewardConfig = RewardConfig()) -> float:
    """R_term (eq. 6): -1 - v for a collision or traffic infraction, -1 for deviation or blockage, else 0."""
    if event is None:
        return 0.0
    if event in _SPEED_PENALISED:
        return -config.terminal_penalty - speed
    return -config.terminal_penalty


def compute_reward(snapshot: Snapshot, steer: float, previous_steer: float, event: TerminalEvent | None,
                   config: RewardConfig = RewardConfig()) -> RewardTerms:
    """The reward for arriving in ``snapshot`` after commanding ``steer`` (previous step: ``previous_steer``).

    ``event`` is the event that ends the episode on this step (None while it goes on); it alone decides
    R_term, so the caller's termination rules (training or evaluation) decide what is penalised.
    """
    speed = planar_speed(snapshot.ego)
    target = desired_speed(snapshot, config)
    jerk = abs(steer - previous_steer) > config.steer_change_threshold
    return RewardTerms(
        speed=1.0 - abs(speed - target) / config.max_speed,
        position=-config.position_weight * abs(snapshot.progress.lateral_distance),
        rotation=-abs(snapshot.progress.heading_error),
        action=-config.steer_change_penalty if jerk else 0.0,
        terminal=terminal_reward(event, speed, config),
        desired_speed=target,
    )
