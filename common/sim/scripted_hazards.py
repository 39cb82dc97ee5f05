"""What the scripted expert must slow down for, read from the world's ground truth along its route.

Every hazard becomes an ``Obstacle``: a gap along the route from the ego's front bumper to where it must
stand, and the obstacle's speed along the route. The driver's speed law (``common.sim.scripted``) then
keeps a time gap to the nearest one. Unlike the reward's hazard rules (a 45° cone within 9.5 m, Roach's),
hazards are looked for in a corridor that follows the route as far as the expert needs to stop from its
speed with plan mode's −3.2 m/s² (``HazardConfig.lookahead``):

- vehicles whose box reaches into the corridor now (leaders, cars standing in a junction);
- vehicles crossing the route (heading away from the route's by more than ``crossing_angle``), predicted
  on a straight line at their speed for ``prediction_time``, when they would reach the corridor before
  the ego has driven past that point (Roach's "challenge" hazards, a time window instead of a radius);
- in the junctions ahead, oncoming vehicles too, and all of them further ahead in time: a left turn
  yields to the traffic it crosses, which has the right of way;
- walkers in a wider corridor now, and walkers predicted to walk into it, with the same time window;
- red lights, yellow lights the ego can still stop for, and stop signs still owed, at their stop lines.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from common.sim.rules import box_corners
from common.sim.state import Boxes, Route, Snapshot
from common.vehicle import VehicleGeometry


@dataclasses.dataclass(frozen=True)
class HazardConfig:
    """Geometry of the hazard tests."""

    lookahead: float = 45.0
    """How far along the route hazards are looked for [m]: stopping from 6 m/s at 2 m/s² with a 1.5 s
    gap takes about 20 m; the rest lets crossing traffic be seen early."""
    vehicle_margin: float = 0.4
    """Corridor half-width for vehicles beyond the ego's half-width [m]."""
    walker_margin: float = 0.6
    """Corridor half-width for walkers beyond the ego's half-width [m]."""
    prediction_time: float = 3.0
    """How far ahead in time crossing vehicles and walkers are extrapolated [s]."""
    prediction_step: float = 0.25
    """Time between the extrapolated positions [s]."""
    crossing_angle: float = math.radians(30.0)
    """Vehicles whose heading differs from the route's by more than this (and less than 180° minus it)
    cross the route and are extrapolated; the others follow or oncome in their lanes [rad]."""
    pass_margin: float = 1.5
    """The ego must have driven past a predicted conflict this long before the other arrives [s]."""
    junction_prediction_time: float = 5.0
    """How far ahead in time vehicles are extrapolated where they would meet the route inside a junction
    [s]: a left turn must wait for oncoming traffic still 40 m off at urban speed, as it crosses the whole
    junction before the turn is done."""
    moving_speed: float = 0.5
    """Agents slower than this are not extrapolated [m/s]."""
    yellow_decel: float = 3.0
    """Stop for a yellow light only if it takes at most this deceleration [m/s²]."""


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """Something ahead on the route the ego must not drive into."""

    gap: float
    """Distance along the route from the ego's front bumper to the obstacle's near side [m]."""
    speed: float
    """The obstacle's speed along the route (negative: towards the ego) [m/s]."""
    kind: str
    """"vehicle", "crossing", "junction", "walker", "light" or "stop_sign" (for tracing)."""


class RouteWindow:
    """The route from just behind the ego to ``lookahead`` ahead, to project points onto as (s, d)."""

    def __init__(self, route: Route, arc: np.ndarray, along: float, lookahead: float) -> None:
        first = max(int(np.searchsorted(arc, along - 3.0)) - 1, 0)
        last = min(int(np.searchsorted(arc, along + lookahead)) + 1, len(arc) - 1)
        last = max(last, first + 1)
        self.start = route.points[first:last]
        self.segment = route.points[first + 1:last + 1] - self.start
        self.seg_length = np.maximum(np.linalg.norm(self.segment, axis=1), 1e-9)
        self.tangent = self.segment / self.seg_length[:, None]
        self.arc = arc[first:last]
        self.end_arc = float(arc[last])

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, 2) points → arc length s, signed lateral offset d (left +) and the route heading there."""
        relative = points[:, None, :] - self.start[None, :, :]  # (K, M, 2)
        t = np.clip(np.einsum("kmi,mi->km", relative, self.tangent), 0.0, self.seg_length[None, :])
        foot = self.start[None] + t[..., None] * self.tangent[None]
        distance = np.linalg.norm(points[:, None, :] - foot, axis=2)
        nearest = np.argmin(distance, axis=1)
        rows = np.arange(len(points))
        rel = relative[rows, nearest]
        tangent = self.tangent[nearest]
        s = self.arc[nearest] + t[rows, nearest]
        d = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
        return s, d, np.arctan2(tangent[:, 1], tangent[:, 0])


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _box_extent(window: RouteWindow, boxes: Boxes, xy: np.ndarray, half_width: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box at centres ``xy`` ((N, 2), or (T, N, 2) for T instants at once): whether it reaches into the
    corridor, and its nearest and farthest arc length; shaped (N,) or (T, N)."""
    shape = xy.shape[:-1]
    flat = xy.reshape(-1, 2)
    count = len(boxes)
    repeat = len(flat) // max(count, 1)
    yaw, length, width = (np.tile(v, repeat) for v in (boxes.yaw, boxes.length, boxes.width))
    if (length < 1.5).all():
        # walkers: their centre, the corridor grown by their radius
        s, d, _ = window.project(flat)
        radius = np.hypot(length, width) / 2
        inside = np.abs(d) < half_width + radius
        return inside.reshape(shape), (s - radius).reshape(shape), (s + radius).reshape(shape)
    corners = box_corners(flat[:, 0], flat[:, 1], yaw, length, width)  # (K, 4, 2)
    # the front and rear midpoints too, so a long box straddling a curve is not missed between its corners
    probes = np.concatenate([corners, (corners[:, [0]] + corners[:, [3]]) / 2,
                             (corners[:, [1]] + corners[:, [2]]) / 2], axis=1)
    k, n = probes.shape[:2]
    s, d, _ = window.project(probes.reshape(-1, 2))
    s, d = s.reshape(k, n), d.reshape(k, n)
    inside = (d.min(axis=1) < half_width) & (d.max(axis=1) > -half_width)
    return inside.reshape(shape), s.min(axis=1).reshape(shape), s.max(axis=1).reshape(shape)


def vehicle_obstacles(snapshot: Snapshot, window: RouteWindow, geometry: VehicleGeometry,
                      config: HazardConfig, accel: dict[str, float] | None = None,
                      predict: bool = True, junctions: Sequence[tuple[float, float]] = ()) -> list[Obstacle]:
    """Vehicles in the corridor now and (``predict``) crossing vehicles that will be; ``accel``: each
    vehicle's acceleration by id [m/s²], so one braking for its own stop line is seen to stop short;
    ``junctions``: (start, end) arc lengths of the route's junction lanes, where every moving vehicle,
    oncoming ones too, is predicted ``junction_prediction_time`` ahead."""
    boxes, ego = snapshot.vehicles, snapshot.ego
    if len(boxes) == 0:
        return []
    along = snapshot.progress.distance_along
    front = along + geometry.length / 2
    half_width = geometry.width / 2 + config.vehicle_margin
    near = np.hypot(boxes.xy[:, 0] - ego.x, boxes.xy[:, 1] - ego.y) < config.lookahead + 10.0
    if not near.any():
        return []
    boxes = _select(boxes, near)
    obstacles = []
    inside, s_near, s_far = _box_extent(window, boxes, boxes.xy, half_width)
    s_centre, _, route_yaw = window.project(boxes.xy)
    relative = _wrap(boxes.yaw - route_yaw)
    along_speed = boxes.speed * np.cos(relative)
    for i in np.flatnonzero(inside & (s_far > front - 0.5) & (s_near < along + config.lookahead)):
        obstacles.append(Obstacle(max(float(s_near[i] - front), 0.0), float(along_speed[i]), "vehicle"))
    if not predict:
        return obstacles
    crossing = (~inside & (boxes.speed > config.moving_speed) & (np.abs(relative) > config.crossing_angle)
                & (np.abs(relative) < math.pi - config.crossing_angle) & (s_centre > along))
    obstacles += _predicted(snapshot, window, _select(boxes, crossing), half_width, geometry, config, "crossing",
                            accel or {})
    if junctions:
        # Through a junction the route turns, so a vehicle's heading against the route where it is now says
        # little about whether its path crosses ours there: every moving vehicle is predicted, further ahead.
        moving = (~inside & (boxes.speed > config.moving_speed) & (np.abs(relative) > config.crossing_angle)
                  & (s_centre > along))
        obstacles += _predicted(snapshot, window, _select(boxes, moving), half_width, geometry, config, "junction",
                                accel or {}, config.junction_prediction_time, junctions)
    return obstacles


def walker_obstacles(snapshot: Snapshot, window: RouteWindow, geometry: VehicleGeometry,
                     config: HazardConfig) -> list[Obstacle]:
    boxes, ego = snapshot.pedestrians, snapshot.ego
    if len(boxes) == 0:
        return []
    near = np.hypot(boxes.xy[:, 0] - ego.x, boxes.xy[:, 1] - ego.y) < config.lookahead + 10.0
    if not near.any():
        return []
    boxes = _select(boxes, near)
    along = snapshot.progress.distance_along
    front = along + geometry.length / 2
    half_width = geometry.width / 2 + config.walker_margin
    inside, s_near, s_far = _box_extent(window, boxes, boxes.xy, half_width)
    if boxes.on_road is not None:
        # one on the kerb beside the lane is no obstacle until it steps off, unless it stands where the
        # ego's own box will pass (walking areas at corners can reach over a turning lane)
        tight, _, _ = _box_extent(window, boxes, boxes.xy, geometry.width / 2 + config.vehicle_margin)
        inside &= boxes.on_road | tight
    obstacles = [Obstacle(max(float(s_near[i] - front), 0.0), 0.0, "walker")
                 for i in np.flatnonzero(inside & (s_far > front - 0.5) & (s_near < along + config.lookahead))]
    _, _, route_yaw = window.project(boxes.xy)
    relative = np.abs(_wrap(boxes.yaw - route_yaw))
    # walking across the route, not along the kerb
    moving = (~inside & (boxes.speed > config.moving_speed) & (relative > config.crossing_angle)
              & (relative < math.pi - config.crossing_angle))
    return obstacles + _predicted(snapshot, window, _select(boxes, moving), half_width, geometry, config, "walker", {})


def _predicted(snapshot: Snapshot, window: RouteWindow, boxes: Boxes, half_width: float,
               geometry: VehicleGeometry, config: HazardConfig, kind: str, accel: dict[str, float],
               horizon: float | None = None, spans: Sequence[tuple[float, float]] = ()) -> list[Obstacle]:
    """Agents extrapolated on a straight line for ``horizon`` seconds (default ``prediction_time``) that
    reach the corridor before the ego has passed there, only within the arc ``spans`` if any are given;
    a braking one (``accel`` by id) only as far as it gets before it stands."""
    if len(boxes) == 0:
        return []
    along = snapshot.progress.distance_along
    front, rear = along + geometry.length / 2, along - geometry.length / 2
    speed = max(snapshot.ego.speed, 0.5)
    direction = np.stack([np.cos(boxes.yaw), np.sin(boxes.yaw)], axis=1)
    horizon = config.prediction_time if horizon is None else horizon
    times = np.arange(config.prediction_step, horizon + 1e-9, config.prediction_step)
    braking = np.array([min(accel.get(agent, 0.0), 0.0) for agent in boxes.ids])
    travelled = boxes.speed[None] * times[:, None] + 0.5 * braking[None] * times[:, None] ** 2
    stop = np.where(braking < -0.1, boxes.speed ** 2 / (2 * np.maximum(-braking, 0.1)), np.inf)
    travelled = np.minimum(travelled, stop[None])  # (T, N)
    future = boxes.xy[None] + travelled[..., None] * direction[None]  # (T, N, 2)
    inside, s_near, s_far = _box_extent(window, boxes, future, half_width)
    ego_clear = (s_far - rear) / speed  # when the ego's rear would be past the conflict
    conflict = (inside & (s_near <= along + config.lookahead) & (s_far >= front)
                & (ego_clear + config.pass_margin >= times[:, None]))
    if spans:
        conflict &= np.any([(s_far >= start) & (s_near <= end) for start, end in spans], axis=0)
    first_hit: dict[int, Obstacle] = {}
    for t, i in zip(*np.nonzero(conflict)):  # time-major: the first hit of each agent comes first
        if i not in first_hit:
            first_hit[i] = Obstacle(max(float(s_near[t, i] - front), 0.0), 0.0, kind)
    return list(first_hit.values())


def signal_obstacles(snapshot: Snapshot, geometry: VehicleGeometry, config: HazardConfig) -> list[Obstacle]:
    """Stop lines of red lights, stoppable yellows and owed stop signs on the route ahead."""
    obstacles = []
    speed = snapshot.ego.speed
    for signal in snapshot.signals:
        if not signal.affects_ego or not math.isfinite(signal.distance):
            continue
        gap = signal.distance - geometry.length / 2
        if gap < -0.5:
            continue  # the front is past the line: go on rather than stop in the junction
        if signal.kind == "light":
            if signal.state == "red" or (signal.state == "yellow"
                                         and speed * speed <= 2 * config.yellow_decel * max(gap, 0.1)):
                obstacles.append(Obstacle(max(gap, 0.0), 0.0, "light"))
        elif signal.state == "stop":
            obstacles.append(Obstacle(max(gap, 0.0), 0.0, "stop_sign"))
    return obstacles


def _select(boxes: Boxes, mask: np.ndarray) -> Boxes:
    return Boxes(
        tuple(np.asarray(boxes.ids, dtype=object)[mask]), boxes.xy[mask], boxes.yaw[mask], boxes.speed[mask],
        boxes.length[mask], boxes.width[mask], None if boxes.on_road is None else boxes.on_road[mask],
    )
