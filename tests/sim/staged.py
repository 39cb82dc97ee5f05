"""Staged scenes for the env tests: hand-placed egos, boxes, signals and a straight two-lane road."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim.state import Boxes, EgoState, RoadMap, RouteProgress, Route, Signal, Snapshot, StepEvents


def ego_state(x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0, **fields) -> EgoState:
    values = dict(x=x, y=y, yaw=yaw, speed=speed, lateral_speed=0.0, accel=0.0, lateral_accel=0.0,
                  yaw_rate=0.0, steer_angle=0.0, throttle=0.0, steer=0.0, brake=0.0, gear=1)
    values.update(fields)
    return EgoState(**values)


def boxes(*entries: tuple, on_road: bool | None = None) -> Boxes:
    """Boxes from (x, y, yaw, length, width[, speed]) tuples."""
    if not entries:
        return Boxes.empty()
    rows = np.array([list(e) + [0.0] * (6 - len(e)) for e in entries], dtype=float)
    return Boxes(
        ids=tuple(f"b{i}" for i in range(len(entries))),
        xy=rows[:, :2].copy(), yaw=rows[:, 2].copy(), speed=rows[:, 5].copy(),
        length=rows[:, 3].copy(), width=rows[:, 4].copy(),
        on_road=None if on_road is None else np.full(len(entries), on_road),
    )


def light(x: float, state: str = "red", distance: float | None = None, kind: str = "light",
          affects_ego: bool = True, half_width: float = 1.6, y: float = 0.0) -> Signal:
    """A stop line across the ego's lane (y = 0 centre) at x, facing an ego heading east."""
    line = np.array([[x, y - half_width], [x, y + half_width]])
    return Signal(kind=kind, line=line, state=state, affects_ego=affects_ego,
                  distance=float(x) if distance is None else distance)


def snapshot(ego: EgoState | None = None, vehicles: Boxes | None = None, pedestrians: Boxes | None = None,
             signals: tuple[Signal, ...] = (), time: float = 0.0, events: StepEvents = StepEvents(),
             lateral_distance: float = 0.0, heading_error: float = 0.0, distance_along: float | None = None,
             speed_limit: float = math.inf) -> Snapshot:
    ego = ego or ego_state()
    return Snapshot(
        time=time, ego=ego,
        vehicles=vehicles if vehicles is not None else Boxes.empty(),
        pedestrians=pedestrians if pedestrians is not None else Boxes.empty(),
        signals=tuple(signals), events=events,
        progress=RouteProgress(distance_along=ego.x + 200.0 if distance_along is None else distance_along,
                               completion=0.0, lateral_distance=lateral_distance, heading_error=heading_error,
                               speed_limit=speed_limit),
    )


def straight_road(length: float = 400.0, lane_width: float = 3.5) -> RoadMap:
    """An east-west road, x in [-length/2, length/2], y in [-lane_width, lane_width].

    Solid edges at y = +-lane_width, a dashed line at y = 0 between the two lanes.
    """
    x0, x1 = -length / 2, length / 2
    return RoadMap(
        name="straight",
        drivable=(np.array([[x0, -lane_width], [x1, -lane_width], [x1, lane_width], [x0, lane_width]]),),
        solid_lines=(np.array([[x0, -lane_width], [x1, -lane_width]]),
                     np.array([[x0, lane_width], [x1, lane_width]])),
        dashed_lines=(np.array([[x0, 0.0], [x1, 0.0]]),),
        bounds=(x0, -lane_width, x1, lane_width),
    )


def straight_route(length: float = 400.0, y: float = 0.0) -> Route:
    xs = np.arange(-length / 2, length / 2 + 0.5, 1.0)
    return Route(points=np.stack([xs, np.full_like(xs, y)], axis=1), lanes=("east_0",))


def replace_ego(snap: Snapshot, **fields) -> Snapshot:
    return dataclasses.replace(snap, ego=dataclasses.replace(snap.ego, **fields))
