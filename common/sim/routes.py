"""Routes on a town's lane graph: A* between points, random long routes that grow as they are driven.

The graph's nodes are car lanes of normal edges; an arc is either a junction connection (to a lane of
the next edge, through the internal lanes that cross the junction) or a change to the neighbouring lane
of the same edge, which costs a penalty so routes change lanes only when a turn needs it (the search
and the routes through waypoints are in ``lane_search``; their names are re-exported here). A route
is a chain of lane pieces (lane, from, to); its points follow the lane centres, internal junction lanes
included, along a smooth curve through their corners (``common.polyline``), resampled about 1 m apart
(CARLA's route planner uses the same 1 m hop). A lane change is the blend from one lane's centre to
the next over the middle third of the piece of road.
Random routes keep out of dead-end roads where any other way on exists: the turnaround at a dead end
turns 180° within a few metres, which no car can drive. A* likewise takes a turnaround only when no
route without one exists (a start or goal inside a dead-end road), however much shorter it would be.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.sim import lane_search
from common.polyline import arc_length, cut, nearest_on_segments, point_at, polyline_length, project, resample, smooth
from common.sim.lane_search import LanePiece, RouteError, RoutesConfig, plan_route
from common.sim.sumo.road_map import is_car_lane
from common.sim.state import Route

__all__ = ["LaneGraph", "LanePiece", "RouteError", "RoutesConfig", "extend_route", "plan_route", "point_at",
           "random_route"]


@dataclasses.dataclass(frozen=True)
class _Connection:
    to_lane: str
    internal: tuple[str, ...]
    """Internal junction lanes crossed on the way, in order."""
    length: float
    """Length of the internal lanes [m]."""
    turnaround: bool = False
    """A U-turn onto the opposite lane (SUMO builds them only at dead ends): about 180° within a few
    metres, tighter than any car can steer, so routes take one only when nothing else leads on."""


ROUND_KINKS_OVER = 2.0
"""Polyline corners closer than this are merged before the route's curve is drawn through them [m]:
SUMO joins junction lanes to roads with short kinks (Town01: 23° within 0.4 m) no car can follow."""

class LaneGraph:
    """Car lanes of a net and how they connect; built once per town."""

    def __init__(self, net) -> None:
        self.shapes: dict[str, np.ndarray] = {}
        self.lengths: dict[str, float] = {}
        self.edge_of: dict[str, str] = {}
        self.widths: dict[str, float] = {}
        self.speeds: dict[str, float] = {}
        """Speed limit of each car lane, internal ones included [m/s]."""
        self.connections: dict[str, list[_Connection]] = {}
        self.crossing: dict[str, tuple[str, _Connection]] = {}
        """Internal junction lane -> (lane it leaves from, the connection it belongs to)."""
        self.neighbours: dict[str, list[str]] = {}
        for edge in net.getEdges():
            for lane in edge.getLanes():
                if is_car_lane(lane):
                    self.shapes[lane.getID()] = np.asarray(lane.getShape(), dtype=float)
                    self.lengths[lane.getID()] = polyline_length(self.shapes[lane.getID()])
                    self.edge_of[lane.getID()] = edge.getID()
                    self.widths[lane.getID()] = lane.getWidth()
                    self.speeds[lane.getID()] = lane.getSpeed()
        self.lanes = tuple(lane for lane in self.shapes if not lane.startswith(":"))
        for edge in net.getEdges():
            if edge.getFunction() != "":
                continue
            car = [lane.getID() for lane in edge.getLanes() if is_car_lane(lane)]
            for k, lane_id in enumerate(car):
                self.neighbours[lane_id] = [car[j] for j in (k - 1, k + 1) if 0 <= j < len(car)]
            for lane in edge.getLanes():
                if not is_car_lane(lane):
                    continue
                found = []
                for connection in lane.getOutgoing():
                    target = connection.getToLane()
                    if not is_car_lane(target) or target.getEdge().getFunction() != "":
                        continue
                    internal = self._internal_chain(net, connection.getViaLaneID(), target.getID())
                    length = sum(self.lengths.get(i, 0.0) for i in internal)
                    found.append(_Connection(target.getID(), internal, length, connection.getDirection() == "t"))
                    for crossed in internal:
                        self.crossing.setdefault(crossed, (lane.getID(), found[-1]))
                self.connections[lane.getID()] = found
        # Lanes from which driving can go on for ever: a random walk must not enter a lane that only
        # ends (the right lane of a dead-end road, whose turnaround leaves from the left lane). ``onward``:
        # the same without turnarounds, so random routes keep out of dead-end roads altogether.
        self.endless = self._endless(lambda connection: True)
        self.onward = self._endless(lambda connection: not connection.turnaround)
        # Junction lanes can be located too, but only those a connection crosses can be routed through.
        self._locatable = self.lanes + tuple(lane for lane in self.crossing if lane in self.shapes)
        starts = [self.shapes[lane][:-1] for lane in self._locatable]
        ends = [self.shapes[lane][1:] for lane in self._locatable]
        self._segment_start = np.concatenate(starts)
        self._segment_end = np.concatenate(ends)
        self._segment_lane = np.concatenate([np.full(len(s), i) for i, s in enumerate(starts)])
        self._segment_half_width = np.concatenate(
            [np.full(len(s), self.widths[lane] / 2) for lane, s in zip(self._locatable, starts)])
        self._segment_internal = np.concatenate(
            [np.full(len(s), lane.startswith(":")) for lane, s in zip(self._locatable, starts)])
        self._segment_offset = np.concatenate([arc_length(self.shapes[lane])[:-1] for lane in self._locatable])

    def _endless(self, usable) -> set[str]:
        """Lanes from which ``usable`` connections lead on for ever (prune lanes that only end, repeatedly)."""
        endless = set(self.connections)
        while True:
            trapped = {lane for lane in endless
                       if not any(usable(c) and c.to_lane in endless for c in self.connections[lane])}
            if not trapped:
                return endless
            endless -= trapped

    def onward_connections(self, lane: str) -> list[_Connection]:
        """Ways on from ``lane`` for a random route: into lanes that lead on without turnarounds, or (a
        lane already inside a dead-end road, or a town with no through roads) any way on at all."""
        connections = self.connections.get(lane, [])
        return ([c for c in connections if not c.turnaround and c.to_lane in self.onward]
                or [c for c in connections if c.to_lane in self.endless])

    @staticmethod
    def _internal_chain(net, via: str, destination: str) -> tuple[str, ...]:
        chain = []
        while via and via != destination and via.startswith(":") and len(chain) < 8:
            chain.append(via)
            outgoing = net.getLane(via).getOutgoing()
            via = (outgoing[0].getViaLaneID() or outgoing[0].getToLane().getID()) if outgoing else ""
        return tuple(chain)

    # --- where a point is ------------------------------------------------------------------------

    def locate(
        self, xy, heading: float | None = None, max_distance: float = 10.0, junctions: bool = False
    ) -> tuple[str, float]:
        """Nearest car lane to (x, y) and the distance along it [m].

        As CARLA's ``Map.get_waypoint``: the nearest lane centre wins, whatever its direction (the yaw
        in route files is not reliable: Town03 route 13 gives a northbound lane a southbound yaw).
        ``heading`` [rad] only chooses among the lanes whose surface holds the point: a point on the
        line between two lanes, or where junction lanes overlap, takes a lane running its way.
        ``junctions``: junction lanes count too (a waypoint inside a junction then fixes the turn);
        a normal lane wins a tie with them, as at a junction's border.
        """
        return self.candidates(xy, heading, max_distance, junctions)[0]

    def candidates(
        self, xy, heading: float | None = None, max_distance: float = 10.0, junctions: bool = False
    ) -> list[tuple[str, float]]:
        """``locate``'s answer first; if that is a junction lane, then the other junction lanes whose
        surface holds the point (running its way, given a heading): where junction lanes overlap
        (lanes merging through a junction), any of them may be the one meant."""
        point = np.asarray(xy, dtype=float)
        segment = self._segment_end - self._segment_start
        t, squared, distance = nearest_on_segments(self._segment_start, segment, point)
        usable = np.ones(len(distance), bool) if junctions else ~self._segment_internal
        rank = np.where(usable, distance + 1e-6 * self._segment_internal, np.inf)
        holding = (distance <= self._segment_half_width) & usable
        if heading is not None:
            direction = np.array([math.cos(heading), math.sin(heading)])
            if (holding & (segment @ direction > 0)).any():
                holding &= segment @ direction > 0
        best = int(np.argmin(np.where(holding, rank, np.inf))) if holding.any() else int(np.argmin(rank))
        if distance[best] > max_distance:
            raise RouteError(
                f"point ({point[0]:.1f}, {point[1]:.1f}) is {distance[best]:.1f} m from the nearest car lane "
                f"(at most {max_distance} m allowed)"
            )
        found: dict[str, tuple[float, float]] = {}
        others = np.flatnonzero(holding & self._segment_internal) if self._segment_internal[best] else []
        for k in [best] + sorted(others, key=lambda k: rank[k]):
            lane = self._locatable[self._segment_lane[k]]
            if lane not in found:
                found[lane] = (rank[k], self._segment_offset[k] + t[k] * math.sqrt(squared[k]))
        return [(lane, float(along)) for lane, (_, along) in found.items()]

    # --- search ----------------------------------------------------------------------------------

    def shortest_path(
        self, start: tuple[str, float], goal: tuple[str, float], lane_change_cost: float = 30.0,
        avoid_turnarounds: bool = True,
    ) -> list[LanePiece]:
        """A* from (lane, s) to (lane, s); the pieces to drive (``lane_search.shortest_path``)."""
        return lane_search.shortest_path(self, start, goal, lane_change_cost, avoid_turnarounds)

    def position_on(self, lane: str, s: float, other: str) -> float:
        """Distance along ``other`` of the point nearest to ``lane`` at ``s`` (lanes side by side) [m]."""
        return s if lane == other else project(self.shapes[other], point_at(self.shapes[lane], s))

    def random_pieces(self, start: tuple[str, float], length: float, rng: np.random.Generator) -> list[LanePiece]:
        """A random drive of at least ``length`` metres from (lane, s), turning at random at junctions."""
        lane, s = start
        pieces = [LanePiece(lane, s, self.lengths[lane])]
        total = self.lengths[lane] - s
        while total < length:
            options = self.onward_connections(lane)
            if not options:
                raise RouteError(f"lane {lane} leads nowhere: every way on from it ends in a dead end")
            lane = options[int(rng.integers(len(options)))].to_lane
            pieces.append(LanePiece(lane, 0.0, self.lengths[lane]))
            total += self.lengths[lane]
        return pieces

    def random_start(self, rng: np.random.Generator, margin: float = 10.0) -> tuple[str, float]:
        """A lane and a distance along it, lanes weighted by length, away from their ends and dead ends."""
        usable = self.onward or self.endless
        lanes = [lane for lane in self.lanes if self.lengths[lane] > 2 * margin + 5.0 and lane in usable]
        weights = np.array([self.lengths[lane] for lane in lanes])
        lane = lanes[int(rng.choice(len(lanes), p=weights / weights.sum()))]
        return lane, float(rng.uniform(margin, self.lengths[lane] - margin))

    # --- geometry --------------------------------------------------------------------------------

    def route(self, pieces: list[LanePiece], spacing: float = 1.0) -> Route:
        """Points along the pieces, internal junction lanes filled in, resampled every ``spacing`` m."""
        polyline, lanes, ends = self.polyline(pieces)
        # The lane polylines sample curves with chords; the route follows a smooth curve through their
        # corners instead (common.polyline), so its curvature is the lane's, not a polygon's.
        points = resample(smooth(polyline, spacing / 4, min_gap=ROUND_KINKS_OVER), spacing)
        return Route(points, lanes, ends, tuple(self.speed_limit(lane) for lane in lanes))

    def speed_limit(self, lane: str) -> float:
        """The map's speed limit on a lane [m/s]. A junction lane has the limit of the lane it leaves
        from: SUMO slows junction lanes for the turn (3.8 m/s on tight procedural corners), which is
        its drivers' model, not a limit of the map."""
        return self.speeds[self.crossing[lane][0]] if lane in self.crossing else self.speeds[lane]

    def polyline(self, pieces: list[LanePiece]) -> tuple[np.ndarray, tuple[str, ...], tuple[float, ...]]:
        """The lane-centre polyline of the pieces as the lanes' shapes give it, junction lanes filled in;
        the lanes it runs through and the arc length at which it leaves each."""
        polylines: list[tuple[np.ndarray, bool]] = []
        """Each part and whether a lane ends with it (a lane change's blend counts to the next lane)."""
        lanes: list[str] = []
        for k, piece in enumerate(pieces):
            polylines.append((cut(self.shapes[piece.lane], piece.start, piece.end), True))
            lanes.append(piece.lane)
            if k + 1 < len(pieces) and pieces[k + 1].lane in self.neighbours.get(piece.lane, []):
                polylines.append((self._blend(piece, pieces[k + 1]), False))
            elif k + 1 < len(pieces):
                for internal in self.between(piece.lane, pieces[k + 1].lane):
                    polylines.append((self.shapes[internal], True))
                    lanes.append(internal)
        raw = []
        ends = []
        length = 0.0
        for polyline, ends_lane in polylines:
            if raw and len(polyline) and np.linalg.norm(raw[-1][-1] - polyline[0]) < 1e-6:
                polyline = polyline[1:]
            if len(polyline):
                start = raw[-1][-1] if raw else polyline[0]
                length += float(np.linalg.norm(polyline[0] - start)) + polyline_length(polyline)
                raw.append(polyline)
            if ends_lane:
                ends.append(length)
        return np.concatenate(raw), tuple(lanes), tuple(ends)

    def _blend(self, piece: LanePiece, to: LanePiece) -> np.ndarray:
        """A lane change from the end of ``piece`` to the start of ``to`` on the lane beside it: the
        point slides across (smoothstep) while both lanes' centres are followed, so the change
        stays on the road where it bends (a straight chord left the road on long curved changes)."""
        a, b = self.shapes[piece.lane], self.shapes[to.lane]
        end = self.position_on(to.lane, to.start, piece.lane)
        count = max(int(math.ceil(abs(end - piece.end))), 1)
        u = np.arange(1, count) / count
        along = piece.end + u * (end - piece.end)
        weight = (3.0 - 2.0 * u) * u * u
        here = np.array([point_at(a, x) for x in along]).reshape(-1, 2)
        there = np.array([point_at(b, self.position_on(piece.lane, x, to.lane)) for x in along]).reshape(-1, 2)
        return (1.0 - weight)[:, None] * here + weight[:, None] * there

    def between(self, lane: str, to_lane: str) -> tuple[str, ...]:
        """The junction lanes driven from the end of ``lane`` to the start of ``to_lane`` (either may be
        a junction lane itself); none for a lane change."""
        if to_lane in self.neighbours.get(lane, []):
            return ()
        if lane.startswith(":"):
            origin, connection = self.crossing[lane]
            chain = connection.internal
            rest = chain[chain.index(lane) + 1:]
            if to_lane == connection.to_lane:
                return rest
            if to_lane in rest:
                return rest[: rest.index(to_lane)]
            raise RouteError(f"junction lane {lane} does not lead to lane {to_lane}")
        if to_lane.startswith(":"):
            origin, connection = self.crossing[to_lane]
            if origin != lane:
                raise RouteError(f"lane {lane} does not lead into junction lane {to_lane}")
            return connection.internal[: connection.internal.index(to_lane)]
        return self._connection(lane, to_lane).internal

    def _connection(self, lane: str, to_lane: str) -> _Connection:
        for connection in self.connections.get(lane, []):
            if connection.to_lane == to_lane:
                return connection
        raise RouteError(f"lane {lane} does not lead to lane {to_lane}")


def random_route(
    graph: LaneGraph, rng: np.random.Generator, config: RoutesConfig = RoutesConfig()
) -> tuple[Route, list[LanePiece]]:
    pieces = graph.random_pieces(graph.random_start(rng), config.random_route_length, rng)
    return graph.route(pieces, config.spacing), pieces


def extend_route(
    graph: LaneGraph, route: Route, pieces: list[LanePiece], rng: np.random.Generator, config: RoutesConfig = RoutesConfig()
) -> tuple[Route, list[LanePiece]]:
    """``route`` (made of ``pieces``, ending at a lane's end) with a random continuation appended.

    The old points are kept exactly, so progress measured along them stays valid.
    """
    last = pieces[-1]
    end = graph.lengths[last.lane]
    if last.end < end - 1e-6:
        raise RouteError(f"only a route that ends at a lane end can be extended; this one stops {end - last.end:.1f} m short")
    options = graph.onward_connections(last.lane)
    if not options:
        raise RouteError(f"route ends on lane {last.lane}, a dead end; it cannot be extended")
    nxt = options[int(rng.integers(len(options)))].to_lane
    more = graph.random_pieces((nxt, 0.0), config.random_route_length, rng)
    tail = graph.route([LanePiece(last.lane, end, end)] + more, config.spacing)
    extended = Route(
        np.concatenate([route.points, tail.points[1:]]),
        route.lanes + tail.lanes[1:],
        route.lane_ends + tuple(route.length + e for e in tail.lane_ends[1:]),
        route.speed_limits + tail.speed_limits[1:],
    )
    return extended, pieces + more


