"""Planning routes through waypoints: how waypoints snap to lanes, junction waypoints, lane changes,
routes that start or end at a lane's very end, and the lane surface around centimetre zig-zags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.sumo import towns
from common.polyline import resample
from common.sim.drivable import DrivableArea
from common.sim.sumo.road_map import lane_polygon, read_net
from common.sim.routes import LaneGraph, LanePiece, RouteError, plan_route, point_at
from common.sim.rules import RouteTracker
from common.sim.state import RoadMap


@pytest.fixture(scope="module")
def graphs(town_cache):
    return {name: LaneGraph(read_net(towns.load_town(name, town_cache).net_path)) for name in ("grid_small", "grid_two_lane")}


def heading_of(graph: LaneGraph, lane: str, s: float) -> float:
    a, b = point_at(graph.shapes[lane], s), point_at(graph.shapes[lane], s + 1.0)
    return math.atan2(b[1] - a[1], b[0] - a[0])


def distance_to(points: np.ndarray, point: np.ndarray) -> float:
    return float(np.min(np.linalg.norm(points - point, axis=1)))


def test_a_waypoint_snaps_to_the_lane_it_lies_on_whatever_its_heading(graphs):
    graph = graphs["grid_small"]
    lane = next(l for l in graph.lanes if graph.lengths[l] > 60)
    point = point_at(graph.shapes[lane], 30.0)
    # Route files carry wrong yaws (Town03 route 13): the lane under the point wins anyway.
    assert graph.locate(point, heading_of(graph, lane, 30.0) + math.pi)[0] == lane
    # On the line between the two directions the heading chooses.
    heading = heading_of(graph, lane, 30.0)
    left = np.array([-math.sin(heading), math.cos(heading)])
    other, s_other = graph.locate(point + 3.5 * left)  # the lane the other way, beside it
    assert other != lane and abs(math.cos(heading_of(graph, other, s_other) - heading) + 1.0) < 0.01
    middle = point + 1.75 * left
    assert graph.locate(middle, heading)[0] == lane
    assert graph.locate(middle, heading + math.pi)[0] == other
    # The error names the distance to the nearest lane (it once gave that of a lane running the other
    # way while it looked only at lanes running the point's way).
    far = point + 500.0
    nearest = min(distance_to(shape, far) for lane_id, shape in graph.shapes.items() if not lane_id.startswith(":"))
    with pytest.raises(RouteError, match=f"is {nearest:.1f} m from the nearest car lane"):
        graph.locate(far, 0.0)


def test_a_waypoint_inside_a_junction_fixes_the_turn_taken_there(graphs):
    graph = graphs["grid_small"]
    # A turning junction lane and a goal that a shorter way than that turn reaches as well.
    for internal, (origin, connection) in graph.crossing.items():
        if graph.lengths[internal] > 8.0 and abs(heading_of(graph, origin, graph.lengths[origin] - 1.0)
                                                  - heading_of(graph, connection.to_lane, 0.0)) % (2 * math.pi) > 1.0:
            break
    inside = point_at(graph.shapes[internal], graph.lengths[internal] / 2)
    start = point_at(graph.shapes[origin], max(graph.lengths[origin] - 30.0, 1.0))
    goal = point_at(graph.shapes[connection.to_lane], 20.0)
    route, pieces = plan_route(graph, np.array([start, inside, goal]))
    assert internal in route.lanes and distance_to(route.points, inside) < 0.3
    # Starting or ending inside the junction starts or ends the route there, on that junction lane.
    from_inside, _ = plan_route(graph, np.array([inside, goal]))
    assert np.linalg.norm(from_inside.points[0] - inside) < 0.1 and from_inside.lanes[0] == internal
    into, _ = plan_route(graph, np.array([start, inside]))
    assert np.linalg.norm(into.points[-1] - inside) < 0.1 and into.lanes[-1] == internal


def test_a_route_may_start_or_end_at_the_very_end_of_a_lane(graphs):
    graph = graphs["grid_small"]
    lane = next(l for l in graph.lanes if graph.lengths[l] > 40 and graph.onward_connections(l))
    nxt = graph.onward_connections(lane)[0].to_lane
    end_of_lane = graph.shapes[lane][-1]
    goal = point_at(graph.shapes[nxt], 20.0)
    # A start exactly at the lane's end is a zero-length first piece; it carries the junction lanes.
    route, pieces = plan_route(graph, np.array([end_of_lane, goal]))
    assert np.linalg.norm(route.points[0] - end_of_lane) < 0.1, "the route starts at the first waypoint"
    assert np.linalg.norm(route.points[-1] - goal) < 0.1
    before = point_at(graph.shapes[lane], graph.lengths[lane] - 20.0)
    ended, _ = plan_route(graph, np.array([before, end_of_lane]))
    assert np.linalg.norm(ended.points[-1] - end_of_lane) < 0.1


def test_a_goal_behind_the_start_on_the_neighbouring_lane_is_reached_by_a_loop(graphs):
    graph = graphs["grid_two_lane"]
    lane = next(l for l in graph.lanes if graph.neighbours.get(l) and graph.lengths[l] > 100)
    other = graph.neighbours[lane][0]
    start, goal = point_at(graph.shapes[lane], 80.0), point_at(graph.shapes[other], 20.0)
    route, pieces = plan_route(graph, np.array([start, goal]))
    assert all(piece.end >= piece.start for piece in pieces), pieces
    assert route.length > 150.0, "around the block, not backwards along the road"
    assert np.linalg.norm(route.points[0] - start) < 0.1 and np.linalg.norm(route.points[-1] - goal) < 0.1


def three_lane_road(tmp_path) -> LaneGraph:
    """A straight 300 m road with three lanes one way, built by netconvert from plain XML."""
    (tmp_path / "road.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="300" y="0"/></nodes>')
    (tmp_path / "road.edg.xml").write_text('<edges><edge id="ab" from="a" to="b" numLanes="3" speed="13.89"/></edges>')
    net = tmp_path / "road.net.xml"
    towns._run([towns.sumo_binary("netconvert"), "-n", str(tmp_path / "road.nod.xml"), "-e", str(tmp_path / "road.edg.xml"),
                "--no-warnings", "-o", str(net)], "building a three-lane road")
    return LaneGraph(read_net(net))


def test_a_route_changes_across_two_lanes_of_one_road(tmp_path):
    graph = three_lane_road(tmp_path)
    start, goal = point_at(graph.shapes["ab_0"], 20.0), point_at(graph.shapes["ab_2"], 280.0)
    route, pieces = plan_route(graph, np.array([start, goal]))
    assert [piece.lane for piece in pieces] == ["ab_0", "ab_1", "ab_2"]
    assert all(piece.end > piece.start for piece in pieces)
    assert route.length == pytest.approx(260.0, abs=1.0)
    lateral = np.abs(np.diff(route.points[:, 1]))
    assert lateral.max() < 0.1, "each change blends over a fifth of the road, not in a jump"


def test_a_lane_that_doubles_back_by_centimetres_stays_drivable_all_over():
    # Town04 lane 25_1: a 2 cm step backwards inside an otherwise smooth curve left a hole in the
    # lane's polygon, so a car driving the centre line was "off road".
    shape = np.array([[847.5, 668.96], [848.69, 667.84], [849.62, 666.5], [850.31, 664.85], [850.30, 664.87],
                      [850.82, 662.99], [851.2, 660.0]])
    polygon = lane_polygon(shape, 3.5)
    area = DrivableArea.from_road_map(RoadMap("zigzag", (polygon,), (), (), (845.0, 655.0, 856.0, 672.0)), tolerance=0.0)
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    s = np.linspace(0.2, along[-1] - 0.2, 200)
    centre = np.stack([np.interp(s, along, shape[:, 0]), np.interp(s, along, shape[:, 1])], axis=1)
    direction = np.gradient(centre, axis=0)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / np.linalg.norm(direction, axis=1, keepdims=True)
    for offset in (-1.2, 0.0, 1.2):
        assert area.contains(centre + offset * normal).all(), f"hole {offset} m from the centre"


def test_the_route_progress_carries_the_speed_limit_of_the_lane_driven(graphs):
    graph = graphs["grid_small"]
    lane = next(l for l in graph.lanes if graph.lengths[l] > 60)
    route = graph.route([LanePiece(lane, 5.0, 55.0)])
    assert route.speed_limits == (graph.speeds[lane],) and graph.speeds[lane] == pytest.approx(13.89)
    x, y = route.points[10]
    assert RouteTracker(route, window=20.0).update(float(x), float(y), 0.0).speed_limit == pytest.approx(13.89)
    # Through a junction the limit is the road's, not SUMO's slower speed for the turn.
    turn = next(c for l in graph.lanes for c in graph.connections[l] if min(graph.speeds[i] for i in c.internal) < 13.0)
    origin = next(l for l in graph.lanes if turn in graph.connections[l])
    through = graph.route([LanePiece(origin, graph.lengths[origin] - 5.0, graph.lengths[origin]), LanePiece(turn.to_lane, 0.0, 5.0)])
    assert set(through.speed_limits) == {13.89}


def test_a_lane_change_on_a_bent_road_stays_on_the_road(town_cache):
    # The change used to be a straight chord from one lane to the other over the middle third of the
    # road, which cut across the bend and off the road (Town04 route 13: 120 m off the lanes).
    graph = LaneGraph(read_net(towns.load_town("curvy_grid", town_cache).net_path))

    def bend(lane: str) -> float:
        shape = graph.shapes[lane]
        chord = shape[-1] - shape[0]
        offsets = np.abs((shape[:, 0] - shape[0, 0]) * chord[1] - (shape[:, 1] - shape[0, 1]) * chord[0])
        return float(offsets.max() / np.linalg.norm(chord))

    lane = max((l for l in graph.lanes if graph.neighbours.get(l) and graph.lengths[l] > 100), key=bend)
    other = graph.neighbours[lane][0]
    assert bend(lane) > 10.0, "a road bent by more than 10 m"
    start, goal = point_at(graph.shapes[lane], 5.0), point_at(graph.shapes[other], graph.lengths[other] - 5.0)
    route, pieces = plan_route(graph, np.array([start, goal]))
    assert [piece.lane for piece in pieces] == [lane, other]
    dense = {l: resample(graph.shapes[l], 0.05) for l in (lane, other)}
    spacing = distance_to(dense[other], point_at(graph.shapes[lane], graph.lengths[lane] / 2))
    # Across the change a point lies between the two centres: its distances to them add up to the
    # lanes' spacing. A chord cut across the bend and swung beyond one of them (and, on Town04 route
    # 13, off the road).
    across = [distance_to(dense[lane], p) + distance_to(dense[other], p) for p in route.points[3:-3]]
    assert max(across) < spacing + 0.3  # the route runs on arcs through the chords: up to 0.2 m outside them
