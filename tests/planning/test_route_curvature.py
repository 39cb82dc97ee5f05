"""The reference line's curvature along every suite route follows the lanes' own turning, without
the ripple a polygon fit gives (the CARLA suites when ../shared/carla is there)."""

from __future__ import annotations

import numpy as np
import pytest

from common.planning import ReferencePath
from common.sim import suites
from common.sim.sumo.road_map import read_net
from common.sim.routes import LaneGraph, plan_route
from common.sim.sumo.towns import load_town

WINDOW = 8.0
"""The lane's turning rate is measured over this much road [m]: exact for a polyline, whatever its chords."""


@pytest.fixture(scope="module")
def town_cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("towns"))


def lane_turning_rate(polyline: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Heading change of the lane polyline over WINDOW metres around each s, divided by WINDOW [1/m]."""
    step = np.diff(polyline, axis=0)
    length = np.linalg.norm(step, axis=1)
    step, length = step[length > 1e-9], length[length > 1e-9]
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    along = np.concatenate([[0.0], np.cumsum(length)])

    def heading_at(x: np.ndarray) -> np.ndarray:
        return heading[np.clip(np.searchsorted(along, x, side="right") - 1, 0, len(heading) - 1)]

    return (heading_at(s + WINDOW / 2) - heading_at(s - WINDOW / 2)) / WINDOW


def curvature_errors(graph: LaneGraph, waypoints: np.ndarray) -> np.ndarray:
    """|κ of the reference line − the lane's turning rate| every 0.5 m, ends left out."""
    route, pieces = plan_route(graph, waypoints)
    reference = ReferencePath.from_points(route.points)
    s = np.arange(WINDOW, reference.length - WINDOW, 0.5)
    kappa = np.array([reference.pose(x).curvature for x in s])
    return np.abs(kappa - lane_turning_rate(graph.polyline(pieces)[0], s))


def check_suite(name: str, carla_dir, town_cache, p99: float, worst: float) -> None:
    suite = suites.load_suite(name, carla_dir, town_cache)
    graphs: dict[str, LaneGraph] = {}
    errors = []
    for entry in suite.entries:
        if entry.town not in graphs:
            graphs[entry.town] = LaneGraph(read_net(load_town(entry.town, town_cache).net_path))
        error = curvature_errors(graphs[entry.town], entry.waypoints)
        assert error.max(initial=0.0) < worst, f"{entry.route_id}: curvature off by {error.max():.2f} 1/m"
        errors.append(error)
    # Fitted through 1 m points on the lane chords the line rippled: 99th percentile 0.26-0.30 1/m.
    assert np.percentile(np.concatenate(errors), 99) < p99


@pytest.mark.parametrize("name", [pytest.param("procedural_eval", marks=pytest.mark.slow), "procedural_smoke"])
def test_the_reference_line_follows_the_lanes_of_the_procedural_suites(town_cache, name):
    # Worst before: 1.16 1/m; left now: tight corners the 8 m window averages out, lane changes.
    check_suite(name, None, town_cache, p99=0.1, worst=0.6)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["leaderboard_training", "leaderboard_testing", "nocrash_empty_Town01", "nocrash_empty_Town02"])
def test_the_reference_line_follows_the_lanes_of_the_carla_suites(carla_dir, town_cache, name):
    # Worst left: lane changes the waypoints force across a lane stub a metre long (Town06_45); the
    # percentile includes the many short lane changes of the Leaderboard routes.
    check_suite(name, carla_dir, town_cache, p99=0.12, worst=1.5)
