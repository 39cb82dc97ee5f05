"""The "+ Rule" emergency brake (DriveAdapter's idea, the paper's "Ours + Rule" rows).

Whatever the policy asks for, brake as hard as the action space allows when a vehicle or a pedestrian
box reaches into a short corridor straight ahead of the ego. The corridor is as wide as the ego plus a
margin and as long as a minimum gap plus the distance covered in a time gap at the current speed.

The rule only replaces the longitudinal command (action[0]: a_lon in ``plan`` mode, accel in ``control``
mode) by its lower bound, so it works unchanged with every action mode; the lateral command passes through.
"""

from __future__ import annotations

import dataclasses
from typing import Any, SupportsFloat

import gymnasium
import numpy as np

from common.sim.state import Boxes, EgoState, Snapshot
from common.vehicle import VehicleGeometry


@dataclasses.dataclass(frozen=True)
class RuleBrakeConfig:
    """Size of the corridor ahead of the ego that triggers the emergency brake."""

    min_gap: float = 2.5
    """Corridor length ahead of the front bumper at standstill [m]."""
    time_gap: float = 0.8
    """Extra corridor length per m/s of ego speed [s]."""
    lateral_margin: float = 0.3
    """Corridor half-width beyond the ego's half-width [m]."""
    pedestrians: bool = True
    """Brake for pedestrians as well as vehicles."""

    def __post_init__(self) -> None:
        for name in ("min_gap", "time_gap", "lateral_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"RuleBrakeConfig.{name} must not be negative, got {getattr(self, name)}")


def _corners_in_ego_frame(boxes: Boxes, ego: EgoState) -> np.ndarray:
    """(N, 4, 2) box corners in the ego frame (x forward, y left) [m]."""
    relative_yaw = boxes.yaw - ego.yaw
    cos_ego, sin_ego = np.cos(ego.yaw), np.sin(ego.yaw)
    dx, dy = boxes.xy[:, 0] - ego.x, boxes.xy[:, 1] - ego.y
    centre = np.stack([cos_ego * dx + sin_ego * dy, -sin_ego * dx + cos_ego * dy], axis=1)
    forward = np.stack([np.cos(relative_yaw), np.sin(relative_yaw)], axis=1) * (boxes.length / 2)[:, None]
    left = np.stack([-np.sin(relative_yaw), np.cos(relative_yaw)], axis=1) * (boxes.width / 2)[:, None]
    return np.stack([centre + forward + left, centre + forward - left,
                     centre - forward - left, centre - forward + left], axis=1)


def _overlaps_rectangle(corners: np.ndarray, x0: float, x1: float, half_width: float) -> np.ndarray:
    """(N,) whether each box (ego-frame corners) overlaps the axis-aligned rectangle [x0, x1] x [-hw, hw].

    Separating-axis test: two rectangles are apart exactly when one of their four edge directions
    separates their projections.
    """
    x, y = corners[..., 0], corners[..., 1]
    apart = (x.max(1) < x0) | (x.min(1) > x1) | (y.max(1) < -half_width) | (y.min(1) > half_width)
    rectangle = np.array([[x0, -half_width], [x1, -half_width], [x1, half_width], [x0, half_width]])
    for edge in (corners[:, 1] - corners[:, 0], corners[:, 3] - corners[:, 0]):
        box_side = np.einsum("nij,nj->ni", corners, edge)
        rectangle_side = rectangle @ edge.T  # (4, N)
        apart |= (box_side.max(1) < rectangle_side.min(0)) | (box_side.min(1) > rectangle_side.max(0))
    return ~apart


def emergency_brake_needed(snapshot: Snapshot, geometry: VehicleGeometry = VehicleGeometry(),
                           config: RuleBrakeConfig = RuleBrakeConfig()) -> bool:
    """Whether a vehicle (or pedestrian) box reaches into the corridor ahead of the ego."""
    ego = snapshot.ego
    front = geometry.length / 2
    x1 = front + config.min_gap + config.time_gap * max(ego.speed, 0.0)
    half_width = geometry.width / 2 + config.lateral_margin
    kinds = (snapshot.vehicles, snapshot.pedestrians) if config.pedestrians else (snapshot.vehicles,)
    for boxes in kinds:
        if len(boxes) and _overlaps_rectangle(_corners_in_ego_frame(boxes, ego), front, x1, half_width).any():
            return True
    return False


def brake_action(action: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``action`` with its longitudinal command (index 0) at the action space's lower bound."""
    braked = np.array(action, dtype=np.float32, copy=True)
    braked[0] = low[0]
    return braked


class RuleBrake(gymnasium.Wrapper):
    """Applies the emergency-brake rule to any PlanRL env; ``info["rule_brake"]`` says when it fired.

    The env must expose its latest ``Snapshot`` as ``unwrapped.snapshot`` (``PlanRLEnv`` does).
    """

    def __init__(self, env: gymnasium.Env, config: RuleBrakeConfig = RuleBrakeConfig(),
                 geometry: VehicleGeometry = VehicleGeometry()) -> None:
        super().__init__(env)
        self.config = config
        self.geometry = geometry

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        snapshot = self.env.unwrapped.snapshot
        fired = snapshot is not None and emergency_brake_needed(snapshot, self.geometry, self.config)
        if fired:
            action = brake_action(action, self.action_space.low)
        observation, reward, terminated, truncated, info = self.env.step(action)
        info["rule_brake"] = fired
        return observation, reward, terminated, truncated, info
