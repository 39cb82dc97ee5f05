"""Infractions and route events, computed in Python from boxes and stop lines (CARLA Leaderboard style).

SUMO's own collision detection does not see our ego properly (``../shared/notes/sumo.md`` A3), so every
check is ours, following ``../shared/notes/roach_facts.md`` §3 and §6:

- collision with a vehicle or pedestrian: oriented boxes overlap (separating-axis test); one agent counts
  again only after ``collision_repeat_time`` (CARLA ignores the same actor for 5 s); in training
  pedestrians' boxes are grown first (``pedestrian_box_scale``, Roach's collision_px);
- static collision: a corner or side midpoint of the ego box leaves the drivable area; it counts again
  only after the box has been wholly back on the road;
- red light: the ego's rear point (0.8 half-lengths behind its centre, as Roach) crosses the stop line of
  a red light while heading along its lane;
- stop sign: the ego's centre crosses a stop line without having been below ``stop_speed`` inside the
  ``stop_zone_length`` before it. The centre is the point ``Signal.distance`` is measured from, so a sign
  reads 'off' from the step the stop is served until the ego has passed the line; the served stop is kept
  until the ego approaches that line anew from beyond its zone, or the line drops out of the nearby ones;
- route deviation: lateral distance to the route beyond ``route_deviation_distance``, or (leaderboard,
  with ``off_route_distance`` set) more than ``off_route_fraction`` of the route driven beyond it;
- blocked: speed below ``blocked_speed`` for ``blocked_time``; in training also (``idle_time``) standing
  that long in all, since the ego last moved, while nothing asks it to wait (the referee's judgement,
  from the reward's desired speed): before a stop sign beyond its zone, through a green light;
- route completion (> 99 % and within ``completion_distance`` of the goal) and timeout.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.polyline import nearest_on_segments
from common.sim.drivable import DrivableArea
from common.sim.state import (  # StopLine re-exported
    Boxes,
    EgoState,
    Route,
    RouteProgress,
    StopLine,
    drawn_half_extents,
)


@dataclasses.dataclass(frozen=True)
class RulesConfig:
    """Thresholds of the rules; training (paper, Roach) and leaderboard evaluation differ."""

    route_deviation_distance: float = 3.5
    """Lateral distance to the route that counts as deviation [m]; training 3.5 (paper §III-E), LB 30."""
    off_route_distance: float | None = None
    """Leaderboard: beyond this lateral distance the ego counts as off its route [m] (LB: 15); None: off."""
    off_route_fraction: float = 0.3
    """Deviation also fires once the distance driven off route exceeds this share of the route length."""
    blocked_speed: float = 0.1
    """Below this the ego counts as standing [m/s]."""
    blocked_time: float = 90.0
    """Standing this long is 'blocked' [s]; Roach 90, current LB 180."""
    max_time: float | None = None
    """Episode time limit [s]; None: no limit (training). Roach eval: 1200."""
    route_timeout: bool = False
    """Add the leaderboard route timeout, 0.8 s per metre of route + 5 s (route length at reset)."""
    completion_distance: float = 10.0
    """The route is complete past 99 % and within this distance of its goal [m]."""
    collision_repeat_time: float = 5.0
    """The same agent counts as a new collision only after this long [s]."""
    offroad_tolerance: float = 0.3
    """The road is grown by this much before the off-road test, so grazing a kerb does not count [m]."""
    stop_zone_length: float = 10.0
    """Stretch before a stop line where the ego's centre must stand once [m]: as far as an owed stop sign
    lowers the reward's desired speed (d0 5 m + ramp 5 m), so standing wherever v* asks it to slow serves
    the stop and v* goes back up; a shorter zone pays standing just outside it for good."""
    stop_speed: float = 0.1
    """Speed that counts as standing at a stop sign [m/s]."""
    idle_time: float | None = 10.0
    """Training: standing this long in all, since the ego last moved, while nothing asks it to wait (no
    light, owed stop sign, vehicle or pedestrian lowers the reward's desired speed) is 'blocked' [s];
    None: off (evaluation). Standing there earns nothing, yet Roach's 90 s blockage alone never ends a
    training episode: a town's restart cuts episodes at 100 s (``EnvConfig.town_steps``), and where one
    did run on, its -1 came 900 steps later (0.99^900 = 1e-4). Trained without it, policies stood for good
    short of stop signs, and through green lights by the mode of their distribution. Time at a red light
    or behind a car does not count, nor is it reset: missed greens add up."""
    pedestrian_box_scale: float | None = 2.0
    """Training: pedestrians' boxes are grown by this factor as the BEV draws them
    (``common.sim.state.drawn_half_extents``) before the collision test: Roach's training-only
    collision_px. An ego that passes a walker that close ends its episode as for a collision. None:
    real boxes (evaluation)."""
    red_light_rear_fraction: float = 0.8
    """The red-light test point sits this many half-lengths behind the ego's centre (Roach: 0.8)."""
    progress_window: float = 40.0
    """Route progress only searches this far ahead of the last matched point [m] (self-crossing routes)."""

    def __post_init__(self) -> None:
        positive = {
            "route_deviation_distance": self.route_deviation_distance, "blocked_time": self.blocked_time,
            "completion_distance": self.completion_distance, "stop_zone_length": self.stop_zone_length,
            "progress_window": self.progress_window,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        if self.off_route_distance is not None and self.off_route_distance <= 0:
            raise ValueError(f"off_route_distance must be positive or None, got {self.off_route_distance}")
        if not 0.0 < self.off_route_fraction <= 1.0:
            raise ValueError(f"off_route_fraction must be in (0, 1], got {self.off_route_fraction}")
        if self.idle_time is not None and self.idle_time <= 0:
            raise ValueError(f"idle_time must be positive or None, got {self.idle_time}")
        if self.pedestrian_box_scale is not None and self.pedestrian_box_scale <= 0:
            raise ValueError(f"pedestrian_box_scale must be positive or None, got {self.pedestrian_box_scale}")
        if self.max_time is not None and self.max_time <= 0:
            raise ValueError(f"max_time must be positive or None, got {self.max_time}")
        if self.blocked_speed < 0 or self.stop_speed < 0 or self.offroad_tolerance < 0:
            raise ValueError("blocked_speed, stop_speed and offroad_tolerance must be non-negative")
        if self.collision_repeat_time < 0:
            raise ValueError("collision_repeat_time must be non-negative")


# --- geometry ---------------------------------------------------------------------------------------


_FORWARD_SIGNS = np.array([1.0, -1.0, -1.0, 1.0])
_LEFT_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """(N, 4, 2) corners of centre-based oriented boxes (scalars or (N,) arrays): front left, rear left,
    rear right, front right."""
    x, y, yaw, length, width = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, float)) for v in (x, y, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.empty((len(x), 4, 2))
    corners[..., 0] = x[:, None] + np.multiply.outer(c * length / 2, _FORWARD_SIGNS) - np.multiply.outer(s * width / 2, _LEFT_SIGNS)
    corners[..., 1] = y[:, None] + np.multiply.outer(s * length / 2, _FORWARD_SIGNS) + np.multiply.outer(c * width / 2, _LEFT_SIGNS)
    return corners


def box_corners_one(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of one box, as ``box_corners``: the ego's, several times a step, where numpy's
    per-call cost outweighs the arithmetic."""
    c, s = math.cos(yaw), math.sin(yaw)
    fx, fy, lx, ly = c * length / 2, s * length / 2, -s * width / 2, c * width / 2
    return np.array([[x + fx + lx, y + fy + ly], [x - fx + lx, y - fy + ly],
                     [x - fx - lx, y - fy - ly], [x + fx - lx, y + fy - ly]])


def boxes_overlap(ego: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(N,) bool: the ego's (4, 2) corners overlap each of ``others`` (N, 4, 2), by separating axes."""
    if len(others) == 0:
        return np.zeros(0, bool)
    ego_axes = np.stack([ego[1] - ego[0], ego[3] - ego[0]])  # (2, 2)
    other_axes = np.stack([others[:, 1] - others[:, 0], others[:, 3] - others[:, 0]], axis=1)  # (N, 2, 2)
    axes = np.concatenate([np.broadcast_to(ego_axes, (len(others), 2, 2)), other_axes], axis=1)  # (N, 4, 2)
    ego_proj = np.einsum("nak,ck->nac", axes, ego)  # (N, 4 axes, 4 corners)
    other_proj = np.einsum("nak,nck->nac", axes, others)
    separated = (ego_proj.max(-1) < other_proj.min(-1)) | (other_proj.max(-1) < ego_proj.min(-1))
    return ~separated.any(axis=1)


def segments_cross(a0, a1, b0, b1) -> bool:
    """The segments a0–a1 and b0–b1 intersect (touching counts)."""

    def side(p, q, r) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    d1, d2 = side(b0, b1, a0), side(b0, b1, a1)
    d3, d4 = side(a0, a1, b0), side(a0, a1, b1)
    return (d1 * d2 <= 0) and (d3 * d4 <= 0) and not (d1 == d2 == 0)


# --- route progress ---------------------------------------------------------------------------------


class RouteTracker:
    """Where the ego is along its route: distance passed (never decreasing), lateral and heading error."""

    def __init__(self, route: Route, window: float) -> None:
        self.window = window
        self.index = 0
        self.replace(route)

    def replace(self, route: Route) -> None:
        """Swap in a route that starts with the same points (an extension); the progress carries over."""
        self.route = route
        self.points = route.points
        self.arc = route.arc_length
        self.index = min(self.index, len(self.points) - 2)

    def update(self, x: float, y: float, yaw: float) -> RouteProgress:
        arc = self.arc
        last = int(np.searchsorted(arc, arc[self.index] + self.window, side="right"))
        low = max(self.index - 2, 0)
        start = self.points[low:max(last, low + 2) - 1]
        end = self.points[low + 1:max(last, low + 2)]
        segment = end - start
        t, squared, distance = nearest_on_segments(start, segment, np.array([x, y]))
        k = int(np.argmin(distance))
        self.index = max(self.index, low + k)
        along = arc[low + k] + t[k] * math.sqrt(squared[k])
        along = max(along, arc[self.index])
        route_yaw = math.atan2(segment[k, 1], segment[k, 0])
        heading_error = math.atan2(math.sin(yaw - route_yaw), math.cos(yaw - route_yaw))
        length = arc[-1]
        return RouteProgress(
            distance_along=float(along),
            completion=float(along / length) if length > 0 else 1.0,
            lateral_distance=float(distance[k]),
            heading_error=float(heading_error),
            speed_limit=self.route.speed_limit_at(float(along)),
        )


class RuleChecker:
    """Per-episode state of every rule; ``check_*`` methods each return what fired this step."""

    def __init__(self, config: RulesConfig, drivable: DrivableArea, length: float, width: float) -> None:
        self.config = config
        self.drivable = drivable
        self.length, self.width = length, width
        self._last_hit: dict[str, float] = {}
        self._off_road = False
        self._standing_since: float | None = 0.0  # the ego starts standing at t = 0
        self._idle = 0.0  # seconds stood with nothing to wait for, since the ego last moved
        self._last_time = 0.0
        self._stop_served: set[str] = set()
        self._deviated = False
        self._off_route_driven = 0.0
        self._completed = False
        self._timed_out = False

    def ego_corners(self, ego: EgoState) -> np.ndarray:
        return box_corners_one(ego.x, ego.y, ego.yaw, self.length, self.width)

    def pedestrian_collisions(self, time: float, ego: EgoState, pedestrians: Boxes) -> tuple[str, ...]:
        """Ids of pedestrians newly touching the ego, their boxes grown in training (``pedestrian_box_scale``)."""
        scale = self.config.pedestrian_box_scale
        if scale is not None and len(pedestrians):
            half_length, half_width = drawn_half_extents(pedestrians.length, pedestrians.width, scale)
            pedestrians = dataclasses.replace(pedestrians, length=2 * half_length, width=2 * half_width)
        return self.collisions(time, ego, pedestrians)

    def collisions(self, time: float, ego: EgoState, others: Boxes) -> tuple[str, ...]:
        """Ids of agents newly touching the ego."""
        if len(others) == 0:
            return ()
        # Only boxes whose circumcircles meet the ego's can touch it: most agents in range are far.
        reach = math.hypot(self.length, self.width) / 2 + np.hypot(others.length, others.width) / 2
        near = np.flatnonzero(np.hypot(others.xy[:, 0] - ego.x, others.xy[:, 1] - ego.y) <= reach)
        if len(near) == 0:
            return ()
        corners = box_corners(others.xy[near, 0], others.xy[near, 1], others.yaw[near], others.length[near],
                              others.width[near])
        touching = near[boxes_overlap(self.ego_corners(ego), corners)]
        hits = []
        for agent in (others.ids[i] for i in touching):
            last = self._last_hit.get(agent)
            if last is None or time - last > self.config.collision_repeat_time:
                hits.append(agent)
            self._last_hit[agent] = time
        return tuple(hits)

    def off_road(self, ego: EgoState) -> bool:
        """True on the step the ego box leaves the drivable area."""
        corners = self.ego_corners(ego)
        probes = np.concatenate([corners, (corners + np.roll(corners, -1, axis=0)) / 2])
        outside = not bool(self.drivable.contains(probes).all())
        fired = outside and not self._off_road
        self._off_road = outside
        return fired

    def _rear_point(self, ego: EgoState) -> np.ndarray:
        back = self.config.red_light_rear_fraction * self.length / 2
        return np.array([ego.x - back * math.cos(ego.yaw), ego.y - back * math.sin(ego.yaw)])

    def red_light(self, previous: EgoState, ego: EgoState, red_lines: list[StopLine]) -> bool:
        """The rear point crossed a red stop line this step, driving along its lane."""
        before, after = self._rear_point(previous), self._rear_point(ego)
        heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
        return any(
            heading @ stop.direction > 0 and segments_cross(before, after, stop.line[0], stop.line[1])
            for stop in red_lines
        )

    def stop_sign(self, previous: EgoState, ego: EgoState, stop_lines: list[StopLine]) -> bool:
        """The centre crossed a stop line without standing in the zone before it.

        ``stop_lines`` are the lines near the ego; a lane's stop stays served (stood at, or passed) while the
        ego is in its zone, on the line or beyond it, and is forgotten once the ego is seen upstream of the
        zone again (a new approach, e.g. on a looping route) or the line is no longer near.
        """
        before, after = np.array([previous.x, previous.y]), np.array([ego.x, ego.y])
        heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
        self._stop_served &= {stop.lane for stop in stop_lines}
        ran = False
        for stop in stop_lines:
            if heading @ stop.direction <= 0 or stop.lateral(after) > stop.half_width + 1.0:
                continue
            distance = stop.signed_distance(after)
            if distance > self.config.stop_zone_length:
                self._stop_served.discard(stop.lane)
            elif distance >= 0.0:
                if ego.speed < self.config.stop_speed:
                    self._stop_served.add(stop.lane)
            elif stop.signed_distance(before) >= 0.0:
                ran = ran or stop.lane not in self._stop_served
                self._stop_served.add(stop.lane)
        return ran

    def owes_stop(self, lane: str) -> bool:
        """The ego has not yet stood at (nor passed) this stop line: drawn 'stop' until then, then 'off'."""
        return lane not in self._stop_served

    def deviation(self, progress: RouteProgress, driven: float, route_length: float) -> bool:
        """Beyond ``route_deviation_distance``, or (leaderboard) ``driven`` metres added up off route."""
        config = self.config
        if config.off_route_distance is not None and progress.lateral_distance > config.off_route_distance:
            self._off_route_driven += driven
        deviated = progress.lateral_distance > config.route_deviation_distance or (
            config.off_route_distance is not None and self._off_route_driven > config.off_route_fraction * route_length
        )
        fired = deviated and not self._deviated
        self._deviated = deviated
        return fired

    def blocked(self, time: float, ego: EgoState, idle: bool = False) -> bool:
        """Standing for ``blocked_time``, or (training) for ``idle_time`` in all while ``idle``: nothing
        asks the ego to wait (the referee's judgement)."""
        step, self._last_time = time - self._last_time, time
        if ego.speed >= self.config.blocked_speed:
            self._standing_since, self._idle = None, 0.0
            return False
        if self._standing_since is None:
            self._standing_since = time
        if idle and self.config.idle_time is not None:
            self._idle += step
            if self._idle >= self.config.idle_time - 1e-9:
                self._standing_since, self._idle = time, 0.0  # count the next blockage afresh
                return True
        if time - self._standing_since >= self.config.blocked_time - 1e-9:
            self._standing_since, self._idle = time, 0.0
            return True
        return False

    def completed(self, progress: RouteProgress, ego: EgoState, route: Route) -> bool:
        if self._completed:
            return False
        goal = route.points[-1]
        done = progress.completion > 0.99 and math.hypot(ego.x - goal[0], ego.y - goal[1]) < self.config.completion_distance
        self._completed = done
        return done

    def timeout(self, time: float, limit: float | None) -> bool:
        if limit is None or self._timed_out or time < limit - 1e-9:
            return False
        self._timed_out = True
        return True


def route_time_limit(config: RulesConfig, route_length: float) -> float | None:
    """The episode's time limit [s]: the smaller of ``max_time`` and the leaderboard route timeout."""
    limits = [config.max_time] if config.max_time is not None else []
    if config.route_timeout:
        limits.append(float(int(0.8 * route_length + 5.0)))
    return min(limits) if limits else None
