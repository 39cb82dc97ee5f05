"""CARLA maps and route files (skipped without ../shared/carla), and the shipped suites."""

from __future__ import annotations

import numpy as np
import pytest

from common.sim import suites
from common.sim.carla import heading_matches, read_route_file
from common.sim.road_map import read_net
from common.sim.routes import LaneGraph
from common.sim.towns import import_opendrive, junction_kinds, net_offset
from common.sim.routes import plan_route
from common.sim.world import World, WorldConfig
from common.vehicle import VehicleControl


@pytest.mark.parametrize("town", ["Town01", "Town02"])
def test_carla_maps_import_and_nocrash_routes_load_onto_them(carla_dir, town_cache, town):
    imported = import_opendrive(carla_dir / "maps" / "xodr" / f"{town}.xodr", town_cache)
    assert "traffic_light" in junction_kinds(imported.net_path).values()
    graph = LaneGraph(read_net(imported.net_path))
    offset = net_offset(imported.net_path)
    routes = read_route_file(carla_dir / "routes" / "nocrash" / town / "routes.xml", town)
    assert len(routes) == 25
    for route in routes:
        planned = route.plan(graph, offset)
        points, headings = route.to_net(offset)
        assert np.linalg.norm(planned.points[0] - points[0]) < 2.0
        assert np.linalg.norm(planned.points[-1] - points[-1]) < 2.0
        assert heading_matches(planned, headings)


def test_leaderboard_routes_load(carla_dir, town_cache):
    suite = suites.load_suite("leaderboard_testing", carla_dir, town_cache)
    town02 = [e for e in suite.entries if e.town.endswith("Town02.xodr")]
    assert len(suite.entries) == 26 and len(town02) == 6
    assert (town02[0].vehicles, town02[0].pedestrians) == (70, 70)
    imported = import_opendrive(carla_dir / "maps" / "xodr" / "Town02.xodr", town_cache)
    graph = LaneGraph(read_net(imported.net_path))

    for entry in town02:
        route, _ = plan_route(graph, entry.waypoints)
        assert route.length > 100.0


def test_a_nocrash_episode_runs_on_town01(carla_dir, town_cache):
    entry = suites.load_suite("nocrash_dense_Town01", carla_dir, town_cache).entries[0]
    assert (entry.vehicles, entry.pedestrians) == (100, 250)
    with World(WorldConfig(cache_dir=town_cache)) as world:
        snapshot = world.reset(entry.town, seed=entry.seed, vehicles=entry.vehicles, pedestrians=entry.pedestrians,
                               route=entry.waypoints)
        assert world.route.length > 100.0 and snapshot.progress.lateral_distance < 2.0
        for _ in range(20):
            snapshot = world.step(VehicleControl(brake=1.0))
        assert not snapshot.events.collided and len(snapshot.vehicles) + len(snapshot.pedestrians) > 0


def test_shipped_suites_load_and_their_routes_plan(town_cache):
    names = suites.suite_names()
    assert {"procedural_eval", "procedural_smoke"} <= set(names)
    suite = suites.load_suite("procedural_eval")
    assert len(suite.entries) == 24
    assert len({e.town for e in suite.entries}) == 3
    smoke = suites.load_suite("procedural_smoke")
    with World(WorldConfig(cache_dir=town_cache)) as world:
        for entry in smoke.entries:
            world.reset(entry.town, seed=entry.seed, route=entry.waypoints)
            assert 100.0 < world.route.length < 250.0
    with pytest.raises(ValueError, match="unknown suite"):
        suites.load_suite("nope")
