"""The "+ Rule" emergency brake (DriveAdapter's idea, the paper's "Ours + Rule" rows).

Whatever the policy asks for, brake as hard as the action space allows when a vehicle or a pedestrian
box reaches into a short corridor ahead of the ego. The corridor is as wide as the ego plus a margin and
as long as a minimum gap plus the distance covered in a time gap at the current speed. It runs from the
ego's front bumper along the route, where the ego is going: straight ahead of the ego (without a route)
it reached across the kerb in every turn, and on NoCrash dense Town02 the rule stopped the ego inside
junctions for cars and walkers beside its way.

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

from common.sim.bev import route_ahead
from common.sim.rules import box_corners, boxes_overlap
from common.sim.state import Route, Snapshot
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
                           config: RuleBrakeConfig = RuleBrakeConfig(), route: Route | None = None,
                           route_arc: np.ndarray | None = None) -> bool:
    """Whether a vehicle (or pedestrian) box reaches into the corridor ahead of the ego: along ``route``
    from the ego's front bumper, or straight ahead without one. ``route_arc``: ``route.arc_length``, where
    the caller keeps it (computing it is most of the cost on a long route)."""
    ego = snapshot.ego
    length = config.min_gap + config.time_gap * max(ego.speed, 0.0)
    width = geometry.width + 2 * config.lateral_margin
    heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
    front = np.array([ego.x, ego.y]) + geometry.length / 2 * heading
    path = np.stack([front, front + length * heading])
    start = snapshot.progress.distance_along + geometry.length / 2  # the bumper, along the route
    arc = None if route is None else route.arc_length if route_arc is None else route_arc
    if arc is not None and start + 1.0 < arc[-1]:  # else straight on: the bumper is at the goal
        # from the bumper itself, which a lateral offset puts beside the route, onto the route a metre on
        path = np.concatenate([front[None], route_ahead(route.points, arc, start + 1.0, length - 1.0)])
    corridor = None
    kinds = (snapshot.vehicles, snapshot.pedestrians) if config.pedestrians else (snapshot.vehicles,)
    for boxes in kinds:
        if not len(boxes):
            continue
        # only boxes near enough to reach the corridor: its length and width from the bumper and their own
        # half diagonal
        reach = length + width + np.hypot(boxes.length, boxes.width) / 2
        near = np.hypot(boxes.xy[:, 0] - front[0], boxes.xy[:, 1] - front[1]) <= reach
        if not near.any():
            continue
        corridor = _boxes_along(path, width) if corridor is None else corridor
        corners = box_corners(boxes.xy[near, 0], boxes.xy[near, 1], boxes.yaw[near], boxes.length[near],
                              boxes.width[near])
        if any(boxes_overlap(box, corridor).any() for box in corners):  # the near boxes are few
            return True
    return False


def _boxes_along(path: np.ndarray, width: float, overlap: float = 0.5) -> np.ndarray:
    """(K, 4, 2) corners of a box of ``width`` on each segment of ``path``; where two meet, each reaches
    ``overlap`` into the other, so a bend's boxes leave no gap at its outside."""
    a, b = path[:-1], path[1:]
    lengths = np.linalg.norm(b - a, axis=1)
    keep = lengths > 1e-6
    a, b, lengths = a[keep], b[keep], lengths[keep]
    back = np.full(len(a), overlap)
    ahead = np.full(len(a), overlap)
    back[0] = ahead[-1] = 0.0  # the corridor itself starts at the bumper and ends where it ends
    unit = (b - a) / lengths[:, None]
    middle = (a + b) / 2 + unit * ((ahead - back) / 2)[:, None]
    yaw = np.arctan2(unit[:, 1], unit[:, 0])
    return box_corners(middle[:, 0], middle[:, 1], yaw, lengths + back + ahead, np.full(len(a), width))


def brake_action(action: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``action`` with its longitudinal command (index 0) at the action space's lower bound."""
    braked = np.array(action, dtype=np.float32, copy=True)
    braked[0] = low[0]
    return braked
