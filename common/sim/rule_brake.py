"""The "+ Rule" emergency brake (DriveAdapter's idea, the paper's "Ours + Rule" rows).

Whatever the policy asks for, brake as hard as the action space allows when a vehicle or a pedestrian
box reaches into a short corridor straight ahead of the ego. The corridor is as wide as the ego plus a
margin and as long as a minimum gap plus the distance covered in a time gap at the current speed.

The rule only replaces the longitudinal command (action[0]: a_lon in ``plan`` mode, accel in ``control``
mode) by its lower bound, so it works unchanged with every action mode; the lateral command passes through.
The env applies it, in one place (``PlanRLEnv.act``, for one ego and for each ego of a shared town), when
``EnvConfig.rule_brake`` is set, with the corridor of ``EnvConfig.rule``; ``info["rule_brake"]`` says
when it fired.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.rules import box_corners, boxes_overlap
from common.sim.state import Snapshot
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


def emergency_brake_needed(snapshot: Snapshot, geometry: VehicleGeometry = VehicleGeometry(),
                           config: RuleBrakeConfig = RuleBrakeConfig()) -> bool:
    """Whether a vehicle (or pedestrian) box reaches into the corridor ahead of the ego."""
    ego = snapshot.ego
    length = config.min_gap + config.time_gap * max(ego.speed, 0.0)
    reach = geometry.length / 2 + length / 2  # ego centre to corridor centre
    corridor = box_corners(ego.x + reach * math.cos(ego.yaw), ego.y + reach * math.sin(ego.yaw), ego.yaw,
                           length, geometry.width + 2 * config.lateral_margin)[0]
    kinds = (snapshot.vehicles, snapshot.pedestrians) if config.pedestrians else (snapshot.vehicles,)
    for boxes in kinds:
        if len(boxes):
            corners = box_corners(boxes.xy[:, 0], boxes.xy[:, 1], boxes.yaw, boxes.length, boxes.width)
            if boxes_overlap(corridor, corners).any():
                return True
    return False


def brake_action(action: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``action`` with its longitudinal command (index 0) at the action space's lower bound."""
    braked = np.array(action, dtype=np.float32, copy=True)
    braked[0] = low[0]
    return braked
