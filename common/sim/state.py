"""What the world hands to the env every step: plain, frozen data, no simulator handles.

The world (``common.sim.sumo.world``) produces these; the raster (``bev``), the reward and the pictures
consume them. All positions are in the world frame of the loaded SUMO net: x east, y north, metres;
yaw counter-clockwise from +x in radians. Boxes are centre-based.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Literal

import numpy as np

from common.events import TerminalEvent
from common.polyline import arc_length
from common.vehicle import EgoState

SignalState = Literal["green", "yellow", "red", "stop", "off"]
"""A traffic light's colour, or a stop sign: "stop" while the ego still owes a stop, "off" after."""


@dataclasses.dataclass(frozen=True)
class Boxes:
    """Oriented boxes of the agents of one kind at one instant."""

    ids: tuple[str, ...]
    xy: np.ndarray
    """(N, 2) box centres [m]."""
    yaw: np.ndarray
    """(N,) headings [rad]."""
    speed: np.ndarray
    """(N,) speeds [m/s]."""
    length: np.ndarray
    """(N,) [m]."""
    width: np.ndarray
    """(N,) [m]."""
    on_road: np.ndarray | None = None
    """(N,) bool, pedestrians only: on a car lane or crossing (Roach ignores those on sidewalks)."""

    @staticmethod
    def empty() -> Boxes:
        zeros = np.zeros(0)
        return Boxes((), np.zeros((0, 2)), zeros, zeros, zeros, zeros)

    def __len__(self) -> int:
        return len(self.ids)


MIN_DRAWN_HALF_EXTENT = 0.8
"""Roach draws every agent's box at least this far from its centre on each side [m], so that a walker
is at least 1.6 m wide."""


def drawn_half_extents(length: np.ndarray, width: np.ndarray, scale: float | np.ndarray,
                       min_half_extent: float = MIN_DRAWN_HALF_EXTENT) -> tuple[np.ndarray, np.ndarray]:
    """(half-lengths, half-widths) [m] of boxes as the BEV draws them: grown by ``scale``, each at least
    ``min_half_extent``. Training's walker collisions test the same boxes (``RulesConfig``)."""
    return np.maximum(length * scale / 2, min_half_extent), np.maximum(width * scale / 2, min_half_extent)


@dataclasses.dataclass(frozen=True)
class StopLine:
    """The end of an incoming lane at a junction controlled by a light or a stop sign."""

    lane: str
    line: np.ndarray
    """(2, 2) end points across the lane [m]."""
    direction: np.ndarray
    """(2,) unit vector of travel at the line."""
    half_width: float
    """Half the lane width [m]."""
    middle: np.ndarray
    """(2,) the line's midpoint, on the lane centre [m]."""

    @staticmethod
    def at_lane_end(lane: str, shape: np.ndarray, width: float) -> StopLine:
        end = shape[-1]
        direction = shape[-1] - shape[-2]
        direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
        normal = np.array([-direction[1], direction[0]])
        line = np.stack([end + normal * width / 2, end - normal * width / 2])
        return StopLine(lane, line, direction, width / 2, end.copy())

    def signed_distance(self, point: np.ndarray) -> float:
        """Distance of ``point`` before the line along the lane (negative once past it) [m]."""
        return float((self.middle - point) @ self.direction)

    def lateral(self, point: np.ndarray) -> float:
        normal = np.array([-self.direction[1], self.direction[0]])
        return abs(float((point - self.middle) @ normal))


@dataclasses.dataclass(frozen=True)
class Signal:
    """A traffic light's stop line, or a stop sign's stop line, as seen this step."""

    kind: Literal["light", "stop_sign"]
    line: np.ndarray
    """(2, 2) end points of the stop line across the lane(s) it controls [m]."""
    state: SignalState
    affects_ego: bool
    """It controls the lane the ego is on or is about to enter on its route."""
    distance: float
    """Distance from the ego to the stop line along the ego's route; inf when not ahead [m]."""
    stop: StopLine | None = None
    """The stop line with its lane, as the rules test it (``common.sim.referee``); None: the rules skip it."""


@dataclasses.dataclass(frozen=True)
class StepEvents:
    """Infractions and route events detected during one step (each fires once, on the step it happens)."""

    collision_vehicle: tuple[str, ...] = ()
    """Ids of vehicles the ego touched."""
    collision_pedestrian: tuple[str, ...] = ()
    collision_static: bool = False
    """The ego's box left the drivable area (kerb, building, off-road)."""
    red_light: bool = False
    stop_sign: bool = False
    route_deviation: bool = False
    blocked: bool = False
    route_completed: bool = False
    timeout: bool = False

    @property
    def collided(self) -> bool:
        return bool(self.collision_vehicle or self.collision_pedestrian or self.collision_static)

    def fired(self) -> list[tuple[str, str]]:
        """(field name, agent id or "") of every infraction and ending this step but completion: one per
        agent hit. The env's counters and the leaderboard record both count from it."""
        found = [("collision_pedestrian", agent) for agent in self.collision_pedestrian]
        found += [("collision_vehicle", agent) for agent in self.collision_vehicle]
        for name in ("collision_static", "red_light", "stop_sign", "blocked", "route_deviation", "timeout"):
            if getattr(self, name):
                found.append((name, ""))
        return found

    def terminal_event(self) -> TerminalEvent | None:
        """The event that ends a training episode, most severe first; None when none fired."""
        if self.collided:
            return "collision"
        if self.red_light:
            return "red_light"
        if self.stop_sign:
            return "stop_sign"
        if self.route_deviation:
            return "route_deviation"
        if self.blocked:
            return "blocked"
        return None


@dataclasses.dataclass(frozen=True)
class RouteProgress:
    """Where the ego is relative to its route."""

    distance_along: float
    """Metres of route passed so far."""
    completion: float
    """distance_along / route length ∈ [0, 1]."""
    lateral_distance: float
    """Unsigned distance from the ego centre to the route line [m]."""
    heading_error: float
    """Ego yaw minus the route heading at the nearest point, wrapped to (−π, π] [rad]."""
    speed_limit: float = math.inf
    """Speed limit of the route lane at ``distance_along``, from the map [m/s]; inf where unknown."""


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The whole world as one step leaves it."""

    time: float
    """Simulated seconds since reset."""
    ego: EgoState
    vehicles: Boxes
    """NPC vehicles near the ego (the ego excluded)."""
    pedestrians: Boxes
    signals: tuple[Signal, ...]
    """Lights and stop signs near the ego."""
    events: StepEvents
    progress: RouteProgress


@dataclasses.dataclass(frozen=True)
class RoadMap:
    """The static geometry of a town, enough to draw it: built once per town by the world."""

    name: str
    drivable: tuple[np.ndarray, ...]
    """Polygons (K, 2) of every surface a car may drive on: car lanes and junction areas."""
    solid_lines: tuple[np.ndarray, ...]
    """Polylines (K, 2) of solid lane boundaries (road edges, centre lines between directions)."""
    dashed_lines: tuple[np.ndarray, ...]
    """Polylines (K, 2) of broken lane boundaries between lanes of one direction."""
    bounds: tuple[float, float, float, float]
    """x_min, y_min, x_max, y_max of everything above [m]."""


@dataclasses.dataclass(frozen=True)
class Route:
    """A drivable route: lane-centre points about 1 m apart, from start to goal."""

    points: np.ndarray
    """(N, 2) [m]."""
    lanes: tuple[str, ...]
    """SUMO lane ids the route drives through, in order (internal junction lanes included)."""
    lane_ends: tuple[float, ...] = ()
    """Arc length along ``points`` at which the route leaves each of ``lanes`` [m]; empty if unknown."""
    speed_limits: tuple[float, ...] = ()
    """Speed limit of each of ``lanes`` from the map [m/s]; empty if unknown."""

    def speed_limit_at(self, distance_along: float) -> float:
        """Speed limit of the route lane at ``distance_along`` metres [m/s]; inf where unknown."""
        if not self.speed_limits or len(self.speed_limits) != len(self.lane_ends):
            return math.inf
        k = min(bisect.bisect_left(self.lane_ends, distance_along), len(self.speed_limits) - 1)
        return self.speed_limits[k]

    @property
    def arc_length(self) -> np.ndarray:
        """(N,) cumulative distance along the points [m]."""
        return arc_length(self.points)

    @property
    def length(self) -> float:
        return float(self.arc_length[-1])
