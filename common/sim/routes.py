"""Routes on a town's lane graph: A* between points, random long routes that grow as they are driven.

The graph's nodes are car lanes of normal edges; an arc is either a junction connection (to a lane of
the next edge, through the internal lanes that cross the junction) or a change to the neighbouring lane
of the same edge, which costs a fixed penalty so routes change lanes only when a turn needs it. A route
is a chain of lane pieces (lane, from, to); its points follow the lane centres, internal junction lanes
included, along a smooth curve through their corners (``curve_fit``), resampled about 1 m apart
(CARLA's route planner uses the same 1 m hop). A lane change is the
straight blend from one lane's centre to the next over the middle third of the piece of road.
Random routes keep out of dead-end roads where any other way on exists: the turnaround at a dead end
turns 180° within a few metres, which no car can drive. A* likewise takes a turnaround only when no
route without one exists (a start or goal inside a dead-end road), however much shorter it would be.
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np

from common.sim.curve_fit import smooth
from common.sim.road_map import is_car_lane
from common.sim.state import Route


class RouteError(ValueError):
    """No drivable route exists between the points asked for, or a point is too far from any lane."""


@dataclasses.dataclass(frozen=True)
class RoutesConfig:
    """How routes are planned and sampled."""

    spacing: float = 1.0
    """Distance between route points [m] (CARLA's 1 m hop)."""
    lane_change_cost: float = 30.0
    """Extra cost of a lane change in the search, in metres of driving."""
    max_snap_distance: float = 10.0
    """A start, goal or waypoint further than this from every car lane is an error [m]."""
    random_route_length: float = 1000.0
    """Length of a random training route, and of each extension (Roach: at least 1000 m) [m]."""

    def __post_init__(self) -> None:
        if not 0.1 <= self.spacing <= 5.0:
            raise ValueError(f"spacing must be in [0.1, 5] m, got {self.spacing}")
        if self.lane_change_cost < 0 or self.max_snap_distance <= 0 or self.random_route_length <= 0:
            raise ValueError("lane_change_cost must be >= 0, max_snap_distance and random_route_length > 0")


@dataclasses.dataclass(frozen=True)
class LanePiece:
    lane: str
    start: float
    """[m] along the lane."""
    end: float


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

LANE_CHANGE_ROOM = 20.0
"""Road a lane change wants [m] (about 2 s at city speed); changing on a shorter lane costs more."""

_BEFORE = "\0before:"
"""Prefix of the search nodes of the start road's lanes before the route has left that road."""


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
                    self.lengths[lane.getID()] = _polyline_length(self.shapes[lane.getID()])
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
        along = [np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.shapes[lane], axis=0), axis=1))[:-1]])
                 for lane in self._locatable]
        self._segment_offset = np.concatenate(along)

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
        squared = np.maximum(np.einsum("ij,ij->i", segment, segment), 1e-12)
        t = np.clip(np.einsum("ij,ij->i", point - self._segment_start, segment) / squared, 0.0, 1.0)
        foot = self._segment_start + t[:, None] * segment
        distance = np.linalg.norm(foot - point, axis=1)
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
        """A* from (lane, s) to (lane, s); the pieces to drive, lane changes as separate pieces.

        ``avoid_turnarounds``: take a turnaround only if no route without one exists (False: a
        turnaround costs its length like any connection).
        """
        if avoid_turnarounds:
            try:
                return self._search(start, goal, lane_change_cost, turnarounds=False)
            except RouteError:
                pass  # inside a dead-end road, or the goal is: the turnaround is the only way
        return self._search(start, goal, lane_change_cost, turnarounds=True)

    def _search(
        self, start: tuple[str, float], goal: tuple[str, float], lane_change_cost: float, turnarounds: bool
    ) -> list[LanePiece]:
        start_lane, start_s = start
        goal_lane, goal_s = goal
        if start_lane == goal_lane and goal_s >= start_s:
            return [LanePiece(start_lane, start_s, goal_s)]
        goal_point = point_at(self.shapes[goal_lane], goal_s)
        start_edge = self.edge_of[start_lane]
        # A goal on the start's road but behind the start (measured on the start lane: lanes of one road
        # differ in length) is reached by leaving the road and coming back: until a connection is
        # taken, the road's lanes are search nodes of their own ("before"), so lane changes alone
        # never reach the goal.
        behind = self.edge_of[goal_lane] == start_edge and self.position_on(goal_lane, goal_s, start_lane) < start_s

        def key(lane: str, left: bool) -> str:
            return _BEFORE + lane if behind and not left and self.edge_of[lane] == start_edge else lane

        def heuristic(lane: str) -> float:
            return float(np.linalg.norm(self.shapes[lane][-1] - goal_point))

        # Cost of a node is metres driven to the lane's start.
        first = key(start_lane, False)
        best: dict[str, float] = {first: 0.0}
        parent: dict[str, tuple[str, str]] = {}
        queue = [(heuristic(start_lane), 0.0, first, start_lane, False)]
        first_length = self.lengths[start_lane] - start_s
        while queue:
            _, cost, node, lane, left = heapq.heappop(queue)
            if cost > best.get(node, math.inf):
                continue
            if node == goal_lane:
                break
            leave = cost + (first_length if node == first else self.lengths[lane])
            steps = [(c.to_lane, leave + c.length, "connect", True) for c in self.connections.get(lane, [])
                     if turnarounds or not c.turnaround]
            # A change wants room (LANE_CHANGE_ROOM): on a shorter lane it costs more, so a route
            # changes on the long road before a stub rather than across the stub in a jump.
            change = lane_change_cost * max(1.0, LANE_CHANGE_ROOM / max(self.lengths[lane], 1e-3))
            steps += [(n, cost + change, "change", left) for n in self.neighbours.get(lane, [])]
            for nxt, nxt_cost, how, nxt_left in steps:
                nxt_node = key(nxt, nxt_left)
                if nxt_cost < best.get(nxt_node, math.inf):
                    best[nxt_node] = nxt_cost
                    parent[nxt_node] = (node, how)
                    heapq.heappush(queue, (nxt_cost + heuristic(nxt), nxt_cost, nxt_node, nxt, nxt_left))
        else:
            raise RouteError(f"no drivable route from lane {start_lane} to lane {goal_lane}")
        chain = [(goal_lane, "")]
        node = goal_lane
        while node != first:
            node, how = parent[node]
            chain.append((node.removeprefix(_BEFORE), how))
        chain.reverse()  # [(lane, how it is left), ...]
        return self._pieces(chain, start_s, goal_s)

    def position_on(self, lane: str, s: float, other: str) -> float:
        """Distance along ``other`` of the point nearest to ``lane`` at ``s`` (lanes side by side) [m]."""
        if lane == other:
            return s
        return _project(self.shapes[other], point_at(self.shapes[lane], s))

    def _pieces(self, chain: list[tuple[str, str]], start_s: float, goal_s: float) -> list[LanePiece]:
        """Turn a lane chain into pieces, splitting each road among its lane changes.

        A road driven with n lane changes is cut into 2n + 1 equal parts, measured on its first lane:
        the lanes hold the even parts, the changes blend across the odd ones.
        """
        pieces: list[LanePiece] = []
        k = 0
        entry = start_s
        while k < len(chain):
            run = [chain[k][0]]
            while chain[k][1] == "change":
                k += 1
                run.append(chain[k][0])
            last = k == len(chain) - 1
            exit_s = goal_s if last else self.lengths[run[-1]]
            if len(run) == 1:
                pieces.append(LanePiece(run[0], entry, max(exit_s, entry)))
            else:
                span = max(self.position_on(run[-1], exit_s, run[0]) - entry, 0.0)
                cuts = entry + span * np.arange(2 * len(run)) / (2 * len(run) - 1)
                for j, lane in enumerate(run):
                    begin = entry if j == 0 else self.position_on(run[0], cuts[2 * j], lane)
                    end = exit_s if j == len(run) - 1 else self.position_on(run[0], cuts[2 * j + 1], lane)
                    pieces.append(LanePiece(lane, begin, max(end, begin)))
            k += 1
            entry = 0.0
        return pieces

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
        # corners instead (curve_fit), so its curvature is the lane's, not a polygon's.
        points = _resample(smooth(polyline, spacing / 4, min_gap=ROUND_KINKS_OVER), spacing)
        return Route(points, lanes, ends, tuple(self.speeds[lane] for lane in lanes))

    def polyline(self, pieces: list[LanePiece]) -> tuple[np.ndarray, tuple[str, ...], tuple[float, ...]]:
        """The lane-centre polyline of the pieces as the lanes' shapes give it, junction lanes filled in;
        the lanes it runs through and the arc length at which it leaves each."""
        polylines: list[np.ndarray] = []
        lanes: list[str] = []
        for k, piece in enumerate(pieces):
            polylines.append(_cut(self.shapes[piece.lane], piece.start, piece.end))
            lanes.append(piece.lane)
            if k + 1 < len(pieces):
                for internal in self._between(piece.lane, pieces[k + 1].lane):
                    polylines.append(self.shapes[internal])
                    lanes.append(internal)
        raw = []
        ends = []
        length = 0.0
        for polyline in polylines:
            if raw and np.linalg.norm(raw[-1][-1] - polyline[0]) < 1e-6:
                polyline = polyline[1:]
            if len(polyline):
                start = raw[-1][-1] if raw else polyline[0]
                length += float(np.linalg.norm(polyline[0] - start)) + _polyline_length(polyline)
                raw.append(polyline)
            ends.append(length)
        return np.concatenate(raw), tuple(lanes), tuple(ends)

    def _between(self, lane: str, to_lane: str) -> tuple[str, ...]:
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


def plan_route(graph: LaneGraph, waypoints, config: RoutesConfig = RoutesConfig(), headings=None) -> tuple[Route, list[LanePiece]]:
    """The shortest drivable route through the waypoints in order.

    ``waypoints``: (N ≥ 2, 2) x, y, or (N, 3) x, y, heading [rad] (each snaps to a lane running its way).
    """
    waypoints = np.asarray(waypoints, dtype=float)
    if waypoints.ndim != 2 or waypoints.shape[1] not in (2, 3) or len(waypoints) < 2:
        raise RouteError(f"a route needs at least two (x, y[, heading]) waypoints, got shape {waypoints.shape}")
    if waypoints.shape[1] == 3:
        waypoints, headings = waypoints[:, :2], waypoints[:, 2]
    pieces: list[LanePiece] = []
    state = _Leg(None, None)
    for k, point in enumerate(waypoints):
        last = k == len(waypoints) - 1
        options = graph.candidates(point, None if headings is None else headings[k], config.max_snap_distance, True)
        if state.cursor is None or len(options) == 1:
            legs = [_leg(graph, state, pieces, *options[0], last, config)]
        else:  # overlapping lanes (junction lanes merging): the one the route reaches by the shortest way
            legs = []
            for option in options:
                try:
                    legs.append(_leg(graph, state, pieces, *option, last, config))
                except RouteError:
                    continue
            if not legs:
                raise RouteError(f"no drivable route to waypoint {k} at ({point[0]:.1f}, {point[1]:.1f})")
        pieces, state = min(legs, key=lambda leg: _driven(graph, leg[0][len(pieces) - 1 if pieces else 0:]))
    return graph.route(pieces, config.spacing), pieces


@dataclasses.dataclass(frozen=True)
class _Leg:
    cursor: tuple[str, float] | None
    """Where the search for the next stop starts: a normal lane and the distance along it."""
    junction: _Connection | None
    """The connection the last stop lies on, when it lies inside a junction."""


def _leg(
    graph: LaneGraph, state: _Leg, pieces: list[LanePiece], lane: str, s: float, last: bool, config: RoutesConfig
) -> tuple[list[LanePiece], _Leg]:
    """The pieces with the way to the next stop (lane, s) appended, and the state after it."""
    pieces = list(pieces)
    if not lane.startswith(":"):
        if state.cursor is not None:
            _extend(pieces, graph.shortest_path(state.cursor, (lane, s), config.lane_change_cost))
        elif last:
            pieces.append(LanePiece(lane, s, s))
        return pieces, _Leg((lane, s), None)
    # A stop inside a junction fixes the way through it: the connection its junction lane belongs to.
    origin, connection = graph.crossing[lane]
    end = s if last else graph.lengths[lane]
    previous = pieces[-1] if pieces else None
    if state.junction is connection and previous is not None and (
        previous.lane != lane and connection.internal.index(lane) > connection.internal.index(previous.lane)
        or previous.lane == lane and s >= previous.start
    ):
        if previous.lane == lane:  # a second stop on the same junction lane
            pieces[-1] = LanePiece(lane, previous.start, end)
        else:
            pieces.append(LanePiece(lane, 0.0, end))
        return pieces, state
    if state.cursor is not None:
        _extend(pieces, graph.shortest_path(state.cursor, (origin, graph.lengths[origin]), config.lane_change_cost))
    pieces.append(LanePiece(lane, s if state.cursor is None else 0.0, end))
    return pieces, _Leg((connection.to_lane, 0.0), connection)


def _driven(graph: LaneGraph, pieces: list[LanePiece]) -> float:
    """Metres driven along the pieces, junction lanes between them included (roughly: changes count as
    the pieces' lengths)."""
    total = sum(piece.end - piece.start for piece in pieces)
    for a, b in zip(pieces, pieces[1:]):
        total += sum(graph.lengths[lane] for lane in graph._between(a.lane, b.lane))
    return total


def _extend(pieces: list[LanePiece], more: list[LanePiece]) -> None:
    """Append ``more``, joining a piece that continues the last one on the same lane.

    Zero-length pieces stay: the lane they name tells which connection leads on (a route through
    waypoints at a lane's very end or start), so dropping one breaks the chain or shifts an end.
    """
    for piece in more:
        if pieces and pieces[-1].lane == piece.lane and abs(pieces[-1].end - piece.start) < 1e-6:
            pieces[-1] = LanePiece(piece.lane, pieces[-1].start, piece.end)
        else:
            pieces.append(piece)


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


# --- polyline helpers ------------------------------------------------------------------------------


def _polyline_length(points: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def point_at(points: np.ndarray, s: float) -> np.ndarray:
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    return np.array([np.interp(s, along, points[:, 0]), np.interp(s, along, points[:, 1])])


def _project(points: np.ndarray, point: np.ndarray) -> float:
    """Arc length of the point of the polyline nearest to ``point``."""
    start, segment = points[:-1], np.diff(points, axis=0)
    squared = np.maximum(np.einsum("ij,ij->i", segment, segment), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", point - start, segment) / squared, 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(start + t[:, None] * segment - point, axis=1)))
    return float(np.sum(np.sqrt(squared[:k])) + t[k] * math.sqrt(squared[k]))


def _cut(points: np.ndarray, start: float, end: float) -> np.ndarray:
    """The part of a polyline between arc lengths ``start`` and ``end``."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    inner = points[(along > start) & (along < end)]
    return np.concatenate([point_at(points, start)[None], inner, point_at(points, end)[None]])


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(along) > 1e-9])
    points, along = points[keep], along[keep]
    count = max(int(math.ceil(along[-1] / spacing)), 1)
    s = np.linspace(0.0, along[-1], count + 1)
    return np.stack([np.interp(s, along, points[:, 0]), np.interp(s, along, points[:, 1])], axis=1)
