"""Procedural towns, the cache, road maps and routes on real nets."""

from __future__ import annotations

import re
from collections import Counter

import cv2
import numpy as np
import pytest

from common.sim.sumo import towns
from common.sim.bev import BevMap
from common.sim.drivable import DrivableArea
from common.sim.sumo.road_map import build_road_map, is_car_lane, lane_polygon, read_net
from common.sim.routes import LaneGraph, LanePiece, RouteError, RoutesConfig, extend_route, plan_route, random_route
from common.sim.suites import SUITE_DIR, load_suite
from common.sim.sumo.towns import JUNCTION_KINDS, TownSpec


@pytest.fixture(scope="module")
def built(town_cache):
    return {name: towns.load_town(name, town_cache) for name in towns.TOWNS}


def test_every_shipped_town_has_every_junction_kind_and_sidewalks(built):
    for name, town in built.items():
        kinds = Counter(towns.junction_kinds(town.net_path).values())
        assert set(JUNCTION_KINDS) <= set(kinds), f"{name}: {dict(kinds)}"
        text = town.net_path.read_text()
        assert 'function="crossing"' in text and 'allow="pedestrian"' in text, name


def test_towns_have_one_and_two_lane_roads_and_curves(built):
    lanes_per_edge = {}
    for name in ("grid_small", "grid_two_lane", "curvy_grid"):
        net = read_net(built[name].net_path)
        lanes_per_edge[name] = {sum(lane.allows("passenger") for lane in e.getLanes()) for e in net.getEdges() if e.getFunction() == ""}
    assert lanes_per_edge["grid_small"] == {1}
    assert lanes_per_edge["grid_two_lane"] == {1, 2}
    net = read_net(built["curvy_grid"].net_path)
    bent = [e for e in net.getEdges() if e.getFunction() == "" and len(e.getShape()) > 6]
    assert len(bent) >= 10


def test_second_load_comes_from_the_cache(town_cache, built, monkeypatch):
    def no_generation(*args):
        raise AssertionError("the cached town was generated again")

    monkeypatch.setattr(towns, "_generate", no_generation)
    again = towns.load_town("curvy_grid", town_cache)
    assert again.net_path == built["curvy_grid"].net_path
    assert not [p for p in again.net_path.parent.parent.iterdir() if p.name.startswith(".")], "temp folders left"


def test_a_changed_seed_is_a_different_town(tmp_path):
    one = towns.build_town("t", TownSpec(size=3, lanes=1, seed=1), tmp_path)
    two = towns.build_town("t", TownSpec(size=3, lanes=1, seed=2), tmp_path)
    assert one.net_path != two.net_path
    assert towns.junction_kinds(one.net_path) != towns.junction_kinds(two.net_path)


def test_bad_town_requests_are_clear_errors(tmp_path):
    with pytest.raises(towns.TownError, match="unknown town"):
        towns.load_town("atlantis", tmp_path)
    with pytest.raises(towns.TownError, match="does not exist"):
        towns.load_town(tmp_path / "missing.xodr", tmp_path)
    with pytest.raises(ValueError, match="lanes"):
        TownSpec(lanes=3)


def test_road_map_covers_lanes_and_not_the_sidewalk(built):
    net = read_net(built["grid_two_lane"].net_path)
    road_map = build_road_map(net, "grid_two_lane")
    area = DrivableArea.from_road_map(road_map, tolerance=0.0)
    assert road_map.solid_lines and road_map.dashed_lines
    edge = next(e for e in net.getEdges() if e.getFunction() == "" and e.getLength() > 60)
    car, sidewalk = edge.getLanes()[1], edge.getLanes()[0]
    assert sidewalk.allows("pedestrian") and not sidewalk.allows("passenger")
    middle = lambda lane: np.asarray(lane.getShape()).mean(axis=0)  # noqa: E731  straight edges: the mid-point
    assert area.contains(middle(car)[None])[0]
    assert not area.contains(middle(sidewalk)[None])[0]


def holes_between_internal_lanes(net, resolution=0.05, clearance=0.3) -> np.ndarray:
    """(N, 2) one point per hole that a junction's internal car lanes enclose, ``clearance`` m off them."""
    by_junction = {}
    for edge in net.getEdges():
        for lane in edge.getLanes():
            if edge.getFunction() == "internal" and is_car_lane(lane):
                by_junction.setdefault(edge.getID()[1:].rsplit("_", 1)[0], []).append(
                    lane_polygon(np.asarray(lane.getShape()), lane.getWidth()))
    points = []
    for polygons in by_junction.values():
        corner = np.concatenate(polygons).min(axis=0) - 1.0
        width, height = np.ceil((np.concatenate(polygons).max(axis=0) - corner + 1.0) / resolution).astype(int)
        road = np.zeros((height, width), np.uint8)
        for polygon in polygons:
            cv2.fillPoly(road, [np.round((polygon - corner) / resolution * 8).astype(np.int32)], 1, cv2.LINE_8, 3)
        count, label = cv2.connectedComponents(1 - road, connectivity=4)
        distance = cv2.distanceTransform(1 - road, cv2.DIST_L2, 5) * resolution
        for k in range(1, count):
            rows, cols = np.nonzero(label == k)
            if rows.min() == 0 or cols.min() == 0 or rows.max() == height - 1 or cols.max() == width - 1:
                continue  # open to the outside of the junction: not a hole
            best = int(np.argmax(distance[rows, cols]))
            if distance[rows[best], cols[best]] > clearance:
                points.append(corner + (np.array([cols[best], rows[best]]) + 0.5) * resolution)
    return np.array(points).reshape(-1, 2)


def test_junction_interiors_are_drivable_in_the_bev_and_sidewalks_are_not(built):
    net = read_net(built["curvy_grid"].net_path)
    road_map = build_road_map(net, "curvy_grid")
    bev = BevMap(road_map)
    ppm = bev.config.pixels_per_metre

    def drivable(points):
        rows = np.floor((bev.origin_y - points[:, 1]) * ppm).astype(int)
        cols = np.floor((points[:, 0] - bev.origin_x) * ppm).astype(int)
        return bev.drivable[rows, cols] > 0

    holes = holes_between_internal_lanes(net)
    assert len(holes) >= 10  # skewed junctions: internal lanes crossing at angles enclose uncovered spots
    assert drivable(holes).all()
    assert DrivableArea.from_road_map(road_map, tolerance=0.0).contains(holes).all()  # the off-road test agrees
    sidewalks = np.array([np.asarray(lane.getShape()).mean(axis=0) for edge in net.getEdges()
                          if edge.getFunction() == "walkingarea" for lane in edge.getLanes()])
    assert len(sidewalks) > 20 and not drivable(sidewalks).any()


def test_routes_follow_lanes_change_lanes_and_extend(built):
    net = read_net(built["grid_two_lane"].net_path)
    graph = LaneGraph(net)
    rng = np.random.default_rng(0)
    route, pieces = random_route(graph, rng, RoutesConfig(random_route_length=500.0))
    steps = np.linalg.norm(np.diff(route.points, axis=0), axis=1)
    assert route.length >= 500.0 and 0.8 < steps.min() and steps.max() <= 1.0 + 1e-9
    assert any(lane.startswith(":") for lane in route.lanes), "junction lanes are part of the route"
    assert len(route.lane_ends) == len(route.lanes) and route.lane_ends[-1] == pytest.approx(route.length, abs=1.0)
    longer, _ = extend_route(graph, route, pieces, rng)
    assert np.array_equal(longer.points[: len(route.points)], route.points) and longer.length > route.length + 400

    # A* to the other lane of a two-lane road: needs one lane change, then matches both ends exactly.
    lane = next(l for l in graph.lanes if graph.neighbours.get(l) and graph.lengths[l] > 100)
    other = graph.neighbours[lane][0]
    start = graph.route([LanePiece(lane, 5.0, 6.0)]).points[0]
    goal = graph.route([LanePiece(other, 95.0, 96.0)]).points[0]
    planned, planned_pieces = plan_route(graph, np.array([start, goal]))
    assert [p.lane for p in planned_pieces] == [lane, other]
    assert np.allclose(planned.points[0], start) and np.allclose(planned.points[-1], goal)
    assert planned.length == pytest.approx(90.0, abs=1.0)
    with pytest.raises(RouteError, match="from the nearest car lane"):
        plan_route(graph, np.array([start, start + 500.0]))


def sharpest_turn(points: np.ndarray, within: float, spacing: float = 1.0) -> float:
    """Largest heading change between route points ``within`` metres apart [deg]."""
    step = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    k = int(round(within / spacing))
    return float(np.degrees(np.abs(heading[k:] - heading[:-k]).max()))


def test_random_routes_take_no_dead_end_turnarounds(built):
    for name, town in built.items():
        net = read_net(town.net_path)
        turnarounds = [c for e in net.getEdges() for lane in e.getLanes() for c in lane.getOutgoing() if c.getDirection() == "t"]
        assert turnarounds, f"{name} has no dead end to avoid"
        graph = LaneGraph(net)
        for seed in range(20):
            rng = np.random.default_rng(seed)
            route, pieces = random_route(graph, rng)
            route, _ = extend_route(graph, route, pieces, rng, RoutesConfig(random_route_length=300.0))
            # a turnaround turns about 180° within 10 m; the sharpest corner of a shipped town is ~140°
            assert sharpest_turn(route.points, within=15.0) < 150.0, f"{name}, seed {seed}"


def takes_turnaround(graph: LaneGraph, pieces: list[LanePiece]) -> bool:
    return any(c.turnaround and c.to_lane == b.lane for a, b in zip(pieces, pieces[1:]) for c in graph.connections.get(a.lane, []))


def reachable_without_turnarounds(graph: LaneGraph, lane: str) -> set[str]:
    seen, todo = {lane}, [lane]
    while todo:
        current = todo.pop()
        for nxt in [c.to_lane for c in graph.connections.get(current, []) if not c.turnaround] + graph.neighbours.get(current, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_a_star_takes_a_turnaround_only_when_no_other_route_exists(built):
    for name, town in built.items():
        graph = LaneGraph(read_net(town.net_path))
        dead_ends = [(lane, c.to_lane) for lane in graph.lanes for c in graph.connections[lane] if c.turnaround]
        avoided = 0
        for into, out_of in dead_ends:
            # From a road leading to the dead-end road to a road leaving where it comes out: the
            # turnaround is the short way; around the block is the drivable one, where there is a block.
            for before in (lane for lane in graph.lanes if any(c.to_lane == into for c in graph.connections[lane])):
                reachable = reachable_without_turnarounds(graph, before)
                for after in (c.to_lane for c in graph.connections[out_of]):
                    start, goal = (before, graph.lengths[before] / 2), (after, graph.lengths[after] / 2)
                    if not takes_turnaround(graph, graph.shortest_path(start, goal, avoid_turnarounds=False)):
                        continue
                    pieces = graph.shortest_path(start, goal)
                    if after in reachable:
                        avoided += 1
                        assert not takes_turnaround(graph, pieces), f"{name}: {before} -> {after}"
                        assert sharpest_turn(graph.route(pieces).points, within=15.0) < 150.0, f"{name}: {before} -> {after}"
                    else:  # a branch with no loop: the turnaround is the only way back
                        assert takes_turnaround(graph, pieces)
        assert avoided, f"{name}: no route where a turnaround is the shorter way"
        # Inside a dead-end road the turnaround is the only way out, and A* still takes it.
        into, out_of = dead_ends[0]
        assert takes_turnaround(graph, graph.shortest_path((into, graph.lengths[into] / 2), (out_of, graph.lengths[out_of] / 2)))


@pytest.mark.parametrize("suite_name", ["procedural_eval", "procedural_smoke"])
def test_shipped_suite_routes_make_no_u_turn_and_have_the_lengths_their_comments_give(built, suite_name):
    text = (SUITE_DIR / f"{suite_name}.toml").read_text()
    commented = {route_id: float(length) for route_id, length in re.findall(r'id = "([^"]+)".*?# length (\d+) m', text, re.S)}
    graphs = {}
    for entry in load_suite(suite_name).entries:
        if entry.town not in graphs:
            graphs[entry.town] = LaneGraph(read_net(built[entry.town].net_path))
        route, _ = plan_route(graphs[entry.town], entry.waypoints)
        assert sharpest_turn(route.points, within=15.0) < 150.0, entry.route_id
        assert route.length == pytest.approx(commented[entry.route_id], abs=1.0), entry.route_id


def test_same_spec_and_seed_give_the_same_net(tmp_path):
    spec = TownSpec(size=3, lanes=2, mixed_lanes=True, jitter=8.0, curved_fraction=0.5, seed=9)
    one = towns.build_town("t", spec, tmp_path / "a").net_path.read_text().splitlines()
    two = towns.build_town("t", spec, tmp_path / "b").net_path.read_text().splitlines()
    body = lambda lines: lines[next(k for k, line in enumerate(lines) if line.startswith("<net ")):]  # noqa: E731  past the header naming temp paths
    assert body(one) == body(two)


def test_a_goal_behind_the_start_on_the_same_lane_is_reached_by_a_loop(built):
    graph = LaneGraph(read_net(built["grid_small"].net_path))
    lane = next(l for l in graph.lanes if graph.lengths[l] > 60)
    pieces = graph.shortest_path((lane, 50.0), (lane, 10.0))
    assert pieces[0] == LanePiece(lane, 50.0, graph.lengths[lane]) and pieces[-1] == LanePiece(lane, 0.0, 10.0)
    route = graph.route(pieces)
    assert route.length > 100.0
    assert np.allclose(route.points[-1], graph.route([LanePiece(lane, 10.0, 11.0)]).points[0])
