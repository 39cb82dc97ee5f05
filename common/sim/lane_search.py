"""Searching a town's lane graph (``routes.LaneGraph``): A* between two lane positions, and the
shortest route through a list of waypoints.

A* works on lanes: a node's cost is the metres driven to the lane's start; an arc is a junction
connection or a change to the neighbouring lane, which costs ``lane_change_cost`` (more on a lane
shorter than ``LANE_CHANGE_ROOM``). A goal behind the start on the start's own road is reached by a
loop. Waypoints snap to the lane under them, junction lanes included (``LaneGraph.candidates``); a
waypoint inside a junction fixes the connection taken there.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from typing import TYPE_CHECKING

import numpy as np

from common.polyline import point_at
from common.sim.state import Route

if TYPE_CHECKING:
    from common.sim.routes import LaneGraph, _Connection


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


LANE_CHANGE_ROOM = 20.0
"""Road a lane change wants [m] (about 2 s at city speed); changing on a shorter lane costs more."""

_BEFORE = "\0before:"
"""Prefix of the search nodes of the start road's lanes before the route has left that road."""


def shortest_path(
    graph: LaneGraph, start: tuple[str, float], goal: tuple[str, float], lane_change_cost: float = 30.0,
    avoid_turnarounds: bool = True,
) -> list[LanePiece]:
    """A* from (lane, s) to (lane, s); the pieces to drive, lane changes as separate pieces.

    ``avoid_turnarounds``: take a turnaround only if no route without one exists (False: a
    turnaround costs its length like any connection).
    """
    if avoid_turnarounds:
        try:
            return _search(graph, start, goal, lane_change_cost, turnarounds=False)
        except RouteError:
            pass  # inside a dead-end road, or the goal is: the turnaround is the only way
    return _search(graph, start, goal, lane_change_cost, turnarounds=True)


def _search(
    graph: LaneGraph, start: tuple[str, float], goal: tuple[str, float], lane_change_cost: float, turnarounds: bool
) -> list[LanePiece]:
    start_lane, start_s = start
    goal_lane, goal_s = goal
    if start_lane == goal_lane and goal_s >= start_s:
        return [LanePiece(start_lane, start_s, goal_s)]
    goal_point = point_at(graph.shapes[goal_lane], goal_s)
    start_edge = graph.edge_of[start_lane]
    # A goal on the start's road but behind the start (measured on the start lane: lanes of one road
    # differ in length) is reached by leaving the road and coming back: until a connection is
    # taken, the road's lanes are search nodes of their own ("before"), so lane changes alone
    # never reach the goal.
    behind = graph.edge_of[goal_lane] == start_edge and graph.position_on(goal_lane, goal_s, start_lane) < start_s

    def key(lane: str, left: bool) -> str:
        return _BEFORE + lane if behind and not left and graph.edge_of[lane] == start_edge else lane

    def heuristic(lane: str) -> float:
        return float(np.linalg.norm(graph.shapes[lane][-1] - goal_point))

    # Cost of a node is metres driven to the lane's start.
    first = key(start_lane, False)
    best: dict[str, float] = {first: 0.0}
    parent: dict[str, tuple[str, str]] = {}
    queue = [(heuristic(start_lane), 0.0, first, start_lane, False)]
    first_length = graph.lengths[start_lane] - start_s
    while queue:
        _, cost, node, lane, left = heapq.heappop(queue)
        if cost > best.get(node, math.inf):
            continue
        if node == goal_lane:
            break
        leave = cost + (first_length if node == first else graph.lengths[lane])
        steps = [(c.to_lane, leave + c.length, "connect", True) for c in graph.connections.get(lane, [])
                 if turnarounds or not c.turnaround]
        # A change wants room (LANE_CHANGE_ROOM): on a shorter lane it costs more, so a route
        # changes on the long road before a stub rather than across the stub in a jump.
        change = lane_change_cost * max(1.0, LANE_CHANGE_ROOM / max(graph.lengths[lane], 1e-3))
        steps += [(n, cost + change, "change", left) for n in graph.neighbours.get(lane, [])]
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
    return _pieces(graph, chain, start_s, goal_s)

def _pieces(graph: LaneGraph, chain: list[tuple[str, str]], start_s: float, goal_s: float) -> list[LanePiece]:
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
        exit_s = goal_s if last else graph.lengths[run[-1]]
        if len(run) == 1:
            pieces.append(LanePiece(run[0], entry, max(exit_s, entry)))
        else:
            span = max(graph.position_on(run[-1], exit_s, run[0]) - entry, 0.0)
            cuts = entry + span * np.arange(2 * len(run)) / (2 * len(run) - 1)
            for j, lane in enumerate(run):
                begin = entry if j == 0 else graph.position_on(run[0], cuts[2 * j], lane)
                end = exit_s if j == len(run) - 1 else graph.position_on(run[0], cuts[2 * j + 1], lane)
                pieces.append(LanePiece(lane, begin, max(end, begin)))
        k += 1
        entry = 0.0
    return pieces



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
        total += sum(graph.lengths[lane] for lane in graph.between(a.lane, b.lane))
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
