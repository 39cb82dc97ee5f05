"""Every route of the CARLA suites plans on the imported maps, and every lane of them is drivable
(skipped without ../shared/carla)."""

from __future__ import annotations

import numpy as np
import pytest

from common.sim import suites
from common.sim.drivable import DrivableArea
from common.sim.sumo.road_map import build_road_map, is_car_lane, offset_polyline, read_net
from common.sim.routes import LaneGraph, plan_route, point_at
from common.sim.sumo.towns import load_town

CARLA_SUITES = ["leaderboard_training", "leaderboard_testing"] + [
    f"nocrash_{level}_{town}" for town in ("Town01", "Town02") for level in ("empty", "regular", "dense")
]
LANE_WIDTH = 3.5


def nearest(points: np.ndarray, point: np.ndarray) -> float:
    start, segment = points[:-1], np.diff(points, axis=0)
    t = np.clip(np.einsum("ij,ij->i", point - start, segment) / np.maximum(np.einsum("ij,ij->i", segment, segment), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(start + t[:, None] * segment - point, axis=1)))


@pytest.fixture(scope="module")
def carla_graphs():
    """Lane graphs by town, built once for all suites."""
    return {}


@pytest.mark.slow
@pytest.mark.parametrize("suite_name", CARLA_SUITES)
def test_every_route_of_the_carla_suites_plans_from_its_first_to_its_last_waypoint(carla_dir, town_cache, carla_graphs, suite_name):
    suite = suites.load_suite(suite_name, carla_dir, town_cache)
    assert len(suite.entries) == {"leaderboard_training": 50, "leaderboard_testing": 26}.get(suite_name, 25)
    for entry in suite.entries:
        if entry.town not in carla_graphs:
            carla_graphs[entry.town] = LaneGraph(read_net(load_town(entry.town, town_cache).net_path))
        graph = carla_graphs[entry.town]
        route, pieces = plan_route(graph, entry.waypoints)
        for end, waypoint in ((route.points[0], entry.waypoints[0]), (route.points[-1], entry.waypoints[-1])):
            lane, s = graph.locate(waypoint[:2], waypoint[2], junctions=True)
            snap = np.linalg.norm(point_at(graph.shapes[lane], s) - waypoint[:2])
            # Within the lane under the waypoint (overlapping junction lanes: the one reached the
            # shortest way); Town05_23 once started 16.5 m off.
            assert np.linalg.norm(end - waypoint[:2]) < snap + LANE_WIDTH / 2 + 0.25, entry.route_id
        assert all(piece.end >= piece.start for piece in pieces), entry.route_id
        for waypoint in entry.waypoints[:, :2]:
            # Within a lane of the waypoint's own lane: some lie up to 9.4 m off every lane of these
            # map versions (Town04 route 35), and a route may take the lane beside a broken one.
            lane, s = graph.locate(waypoint, junctions=True)
            off_map = float(np.linalg.norm(point_at(graph.shapes[lane], s) - waypoint))
            assert nearest(route.points, waypoint) < off_map + LANE_WIDTH + 0.5, (entry.route_id, waypoint)


@pytest.mark.slow
@pytest.mark.parametrize("xodr", ["Town01.xodr", "Town02.xodr", "Town03_pre0910.xodr", "Town04.xodr",
                                  "Town05_pre0910.xodr", "Town06.xodr"])
def test_every_car_lane_of_the_carla_towns_is_drivable_across_its_width(carla_dir, town_cache, xodr):
    net = read_net(load_town(str(carla_dir / "maps" / "xodr" / xodr), town_cache).net_path)
    area = DrivableArea.from_road_map(build_road_map(net, xodr), tolerance=0.0)
    holes = {}
    for edge in net.getEdges():
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if not is_car_lane(lane):
                continue
            for offset in (-0.3 * lane.getWidth(), 0.0, 0.3 * lane.getWidth()):
                line = offset_polyline(np.asarray(lane.getShape()), offset)
                along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
                s = np.arange(0.5, along[-1] - 0.5, 0.2)
                points = np.stack([np.interp(s, along, line[:, 0]), np.interp(s, along, line[:, 1])], axis=1)
                if not area.contains(points).all():
                    holes[lane.getID()] = holes.get(lane.getID(), 0) + int((~area.contains(points)).sum())
    assert not holes, f"off-road spots on lanes (lane: samples): {holes}"


@pytest.mark.slow
def test_the_pre_0910_town03_roundabout_corner_is_connected(carla_dir, town_cache):
    # Road 13 (15 µm) leads into road 14, which names a junction instead of road 13 as predecessor.
    net = read_net(load_town(str(carla_dir / "maps" / "xodr" / "Town03_pre0910.xodr"), town_cache).net_path)
    graph = LaneGraph(net)
    assert {c.to_lane for c in graph.connections["-13_1"]} == {"-14_1"}
