"""CARLA maps and route files (skipped without ../shared/carla), and the shipped suites."""

from __future__ import annotations

from xml.etree import ElementTree

import numpy as np
import pytest

from common.sim import suites
from common.sim.carla import heading_matches, read_route_file
from common.sim.sumo.road_map import read_net
from common.sim.routes import LaneGraph
from common.sim.sumo.town_index import traffic_lights
from common.sim.sumo.towns import (
    LIGHT_MATCH_RADIUS, import_opendrive, junction_kinds, net_offset, traffic_light_positions,
)
from common.sim.routes import plan_route
from common.sim.referee import refereed
from common.sim.sumo.world import World, WorldConfig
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


@pytest.mark.parametrize("town, lights", [("Town03", 11), ("Town05", 15)])
def test_carla_maps_without_signals_take_the_lights_of_the_folders_nets(carla_dir, town_cache, tmp_path, town, lights):
    xodr = carla_dir / "maps" / "xodr" / f"{town}_pre0910.xodr"
    imported = import_opendrive(xodr, town_cache)
    lit = [junction for junction, kind in junction_kinds(imported.net_path).items() if kind == "traffic_light"]
    assert len(lit) == lights
    net = read_net(imported.net_path)
    ours = np.array([net.getNode(junction).getCoord()[:2] for junction in lit]) - net_offset(imported.net_path)
    for light in traffic_light_positions(carla_dir / "maps" / "sumo_net" / f"{town}.net.xml"):
        assert np.hypot(*(ours - light).T).min() < LIGHT_MATCH_RADIUS
    assert {light.tls for light in traffic_lights(net)} == set(lit)  # every light stops car lanes

    alone = tmp_path / "xodr" / xodr.name  # no sumo_net beside it: nothing to take the lights from
    alone.parent.mkdir()
    alone.write_bytes(xodr.read_bytes())
    unlit = read_net(import_opendrive(alone, town_cache).net_path)
    assert not unlit.getTrafficLights()
    assert {e.getID() for e in unlit.getEdges(withInternal=False)} == {e.getID() for e in net.getEdges(withInternal=False)}


@pytest.mark.parametrize("town", ["Town01", "Town03_pre0910"])
def test_a_lit_junction_gives_green_to_one_approach_at_a_time_as_carla_does(carla_dir, town_cache, town):
    imported = import_opendrive(carla_dir / "maps" / "xodr" / f"{town}.xodr", town_cache)
    root = ElementTree.parse(imported.net_path).getroot()
    programs = root.findall("tlLogic")
    assert programs
    for program in programs:
        # link index -> the car edge it leaves; links from walking areas (":...") are crossings
        links = {int(c.get("linkIndex")): c.get("from") for c in root.iter("connection")
                 if c.get("tl") == program.get("id") and not c.get("from").startswith(":")}
        phases = [(float(p.get("duration")), p.get("state")) for p in program.iter("phase")]
        turns = [{links[i] for i, state in enumerate(states) if i in links and state in "Gg"} for _, states in phases]
        for (_, states), green in zip(phases, turns):
            assert len(green) <= 1, f"{town} light {program.get('id')}: {states} lets {sorted(green)} go together"
        approaches = set().union(*turns)
        assert len(approaches) >= 2
        for approach in approaches:  # each in its turn: 10 s green, then 3 s yellow
            mine = [i for i, edge in links.items() if edge == approach]
            assert sum(duration for (duration, _), green in zip(phases, turns) if approach in green) == 10
            assert sum(duration for duration, states in phases if any(states[i] == "y" for i in mine)) == 3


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
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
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
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        for entry in smoke.entries:
            world.reset(entry.town, seed=entry.seed, route=entry.waypoints)
            assert 100.0 < world.route.length < 250.0
    with pytest.raises(ValueError, match="unknown suite"):
        suites.load_suite("nope")


def test_vehicles_on_a_bridge_over_the_ego_are_not_in_its_world(carla_dir, town_cache):
    """Town04's interchanges cross roads on bridges ~11 m up. In 2-D, a car on the bridge stood on the
    ego's lane: it collided with it and blocked the scripted driver (Town04_31, Town04_6, ...)."""
    import libsumo

    below = (518.6, 382.8)  # lane -47_1 (z 0), under lane 39_1 (z 11)
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        world.reset(carla_dir / "maps" / "xodr" / "Town04.xodr", seed=0,
                    route=np.array([[518.6, 370.0, np.pi / 2], [518.5, 440.0, np.pi / 2]]))
        for name, edge, lane, (x, y) in (("bridge", "39", 1, (below[0], 386.0)), ("ahead", "-47", 1, (518.5, 400.0))):
            libsumo.route.add(f"{name}_route", [edge])
            libsumo.vehicle.add(name, f"{name}_route", departLane=str(lane))
            libsumo.vehicle.moveToXY(name, edge, lane, x, y, 90.0 if edge == "39" else 0.0, keepRoute=1)
            libsumo.vehicle.setSpeed(name, 0.0)
        seen = [world.step(VehicleControl(brake=1.0)) for _ in range(5)]
    assert all("ahead" in s.vehicles.ids and "bridge" not in s.vehicles.ids for s in seen[1:])
    assert not any(s.events.collision_vehicle for s in seen)


@pytest.mark.slow
def test_a_walker_sumo_left_frozen_on_a_corner_does_not_block_the_scripted_driver(carla_dir, town_cache):
    """Town03_22: at (85, 197) the ego's right turn clips the corner of a sidewalk where SUMO left walker
    p25 frozen (reporting 1.37 m/s, never moving). The ego waited for it until the route ended blocked."""
    from common.evaluation import evaluate_suite

    env = {"suite": "leaderboard_training", "carla_dir": str(carla_dir), "world": {"cache_dir": str(town_cache)},
           "action_mode": "control"}
    _, (record,) = evaluate_suite("scripted", "PlanRL/Town-v0", env, 1, seed=0, routes=[22], in_process=True)
    assert record.route_id == "Town03_22"
    assert record.ended_by == "completed" and record.route_completion == pytest.approx(100.0)
