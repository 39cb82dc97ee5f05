"""The world with real SUMO: staged infractions, route progress, reproducibility, failures."""

from __future__ import annotations

import math
import os

import libsumo
import numpy as np
import pytest

from common.sim.bev import BevMap, render_bev, route_ahead, world_to_pixels
from common.sim.reward import hazard_pedestrian_distance
from common.sim.routes import LanePiece, RoutesConfig
from common.config import ConfigError, from_dict
from common.sim.referee import refereed
from common.sim.rules import RulesConfig, route_time_limit
from common.sim.state import StepEvents
from common.sim.sumo.world import World, WorldConfig, WorldError
from common.vehicle import VehicleControl

TOWN = "grid_two_lane"


@pytest.fixture
def world(town_cache):
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        yield world


def drive(world, snapshot, follower, speed, steps, until=None):
    """Follow the route at ``speed`` for up to ``steps``; returns every snapshot."""
    seen = [snapshot]
    for _ in range(steps):
        snapshot = world.step(follower(snapshot, world.route, speed))
        seen.append(snapshot)
        if until is not None and until(snapshot):
            break
    return seen


def fired(snapshots, name):
    return [s.time for s in snapshots if getattr(s.events, name)]


def approach_route(world, stop_line, before=40.0):
    """A route from ``before`` metres ahead of a stop line, across the junction and on for 30 m."""
    graph = world.lane_graph
    lane = stop_line.lane
    connection = graph.connections[lane][0]
    length = graph.lengths[lane]
    pieces = [LanePiece(lane, max(length - before, 0.0), length),
              LanePiece(connection.to_lane, 0.0, min(30.0, graph.lengths[connection.to_lane]))]
    return graph.route(pieces)


def lines_with_room(world, kind, room=45.0):
    graph = world.lane_graph
    return [(tls, stop) for tls, stop in world.stop_lines()[kind] if graph.lengths[stop.lane] > room]


def test_driving_into_a_stopped_vehicle_is_a_vehicle_collision(world, follower):
    snapshot = world.reset(TOWN, seed=3)
    arc = world.route.arc_length
    ahead = int(np.searchsorted(arc, 35.0))
    point, after = world.route.points[ahead], world.route.points[ahead + 1]
    yaw = math.atan2(after[1] - point[1], after[0] - point[0])
    libsumo.route.add("parked_route", [world.lane_graph.edge_of[world.route.lanes[0]]])
    libsumo.vehicle.add("parked", "parked_route")
    front = point + 2.5 * np.array([math.cos(yaw), math.sin(yaw)])
    libsumo.vehicle.moveToXY("parked", "", -1, front[0], front[1], 90 - math.degrees(yaw), keepRoute=2)
    libsumo.vehicle.setSpeed("parked", 0.0)
    seen = drive(world, snapshot, follower, 8.0, 120, until=lambda s: bool(s.events.collision_vehicle))
    assert "parked" in seen[2].vehicles.ids
    assert seen[-1].events.collision_vehicle == ("parked",)
    assert 25.0 < seen[-1].progress.distance_along < 35.0  # the ego's front met the parked car's rear
    assert not fired(seen, "collision_static"), "following the route must stay on the road"


def test_a_walker_on_the_road_ahead_is_seen_by_the_bev_the_hazard_rule_and_the_collision_check(world, follower):
    snapshot = world.reset(TOWN, seed=3, pedestrians=5)
    arc = world.route.arc_length
    spot = world.route.points[int(np.searchsorted(arc, 30.0))]
    # The walker starts on the sidewalk farthest from the spot and is held on the ego's lane: SUMO keeps
    # a person moved off its pedestrian network filed under that far edge.
    sidewalks = [lane for lane in libsumo.lane.getIDList()
                 if not lane.startswith(":") and libsumo.lane.getAllowed(lane) == ("pedestrian",)]
    sidewalk = max(sidewalks, key=lambda lane: np.linalg.norm(np.array(libsumo.lane.getShape(lane)) - spot, axis=1).min())
    libsumo.person.add("walker", libsumo.lane.getEdgeID(sidewalk), 1.0)
    world.hold_pedestrian("walker", *spot)
    bev_map = BevMap(world.road_map)
    seen, hazards = [snapshot], []
    for _ in range(120):
        snapshot = world.step(follower(snapshot, world.route, 8.0))
        seen.append(snapshot)
        hazards.append(hazard_pedestrian_distance(snapshot.ego, snapshot.pedestrians))
        if snapshot.events.collision_pedestrian:
            break
    assert libsumo.person.getRoadID("walker") == libsumo.lane.getEdgeID(sidewalk)  # still registered far away
    assert all("walker" in s.pedestrians.ids for s in seen[1:])
    n = next(n for n, s in enumerate(seen) if s.progress.distance_along > 12.0)  # the walker 18 m ahead
    ahead = seen[n]
    k = ahead.pedestrians.ids.index("walker")
    np.testing.assert_allclose(ahead.pedestrians.xy[k], spot, atol=1e-6)
    assert ahead.pedestrians.on_road[k]
    bev = render_bev(bev_map, seen[: n + 1], route_ahead(world.route.points, arc, ahead.progress.distance_along, 80.0))
    col, row = np.round(world_to_pixels(spot[None], ahead.ego.x, ahead.ego.y, ahead.ego.yaw, bev_map.config)[0]).astype(int)
    assert bev[10, row, col] == 255  # the pedestrian channel at t = 0
    near = [h for h in hazards if h is not None]
    assert near and min(near) < 5.0 and max(near) <= 9.5  # the hazard rule slows for it within its range
    assert seen[-1].events.collision_pedestrian == ("walker",)
    assert not any(s.events.collision_vehicle for s in seen)
    assert 25.0 < seen[-1].progress.distance_along < 30.0


def test_a_held_pedestrian_is_added_if_new_and_moves_when_held_elsewhere(world):
    with pytest.raises(WorldError, match="call reset"):
        world.hold_pedestrian("jaywalker", 0.0, 0.0)
    world.reset(TOWN, seed=3)
    spot = world.route.points[int(np.searchsorted(world.route.arc_length, 12.0))]
    world.hold_pedestrian("jaywalker", *spot)
    for _ in range(20):
        snapshot = world.step(VehicleControl(brake=1.0))
    assert snapshot.pedestrians.ids == ("jaywalker",) and bool(snapshot.pedestrians.on_road[0])
    np.testing.assert_allclose(snapshot.pedestrians.xy[0], spot, atol=1e-6)
    world.hold_pedestrian("jaywalker", spot[0] + 80.0, spot[1])  # out of the perception radius
    assert world.step(VehicleControl(brake=1.0)).pedestrians.ids == ()
    assert libsumo.person.getPosition("jaywalker") == pytest.approx((spot[0] + 80.0, spot[1]))


def test_running_a_red_light_is_detected_and_green_is_not(world, follower):
    world.reset(TOWN, seed=0)
    tls, stop = lines_with_room(world, "light")[0]
    route = approach_route(world, stop)
    outcomes = {}
    for colour in "rG":
        snapshot = world.reset(TOWN, seed=0, route=route)
        states = libsumo.trafficlight.getRedYellowGreenState(tls)
        libsumo.trafficlight.setRedYellowGreenState(tls, colour * len(states))
        seen = drive(world, snapshot, follower, 7.0, 200, until=lambda s: s.progress.completion > 0.97)
        mine = [s for s in seen[1].signals if s.kind == "light" and s.affects_ego]
        assert mine and mine[0].state == ("red" if colour == "r" else "green")
        assert 30.0 < mine[0].distance < 45.0
        outcomes[colour] = fired(seen, "red_light")
    assert len(outcomes["r"]) == 1
    assert outcomes["G"] == []


def test_passing_a_stop_sign_without_stopping_is_detected(world, follower):
    world.reset(TOWN, seed=0)
    _, stop = lines_with_room(world, "stop_sign")[0]
    route = approach_route(world, stop)
    half_length = world.config.ego.geometry.length / 2

    def run(stop_first: bool):
        snapshot = world.reset(TOWN, seed=0, route=route)
        seen, stood = [snapshot], 0
        for _ in range(400):
            sign = [s for s in snapshot.signals if s.kind == "stop_sign" and s.affects_ego]
            front_gap = sign[0].distance - half_length if sign else math.inf
            speed = 7.0
            if stop_first and stood < 10 and front_gap < 15.0:
                speed = max(0.0, 0.5 * (front_gap - 2.0))
                stood += snapshot.ego.speed < 0.05
            snapshot = world.step(follower(snapshot, world.route, speed))
            seen.append(snapshot)
            if snapshot.progress.completion > 0.97:
                break
        return seen

    rolled = run(stop_first=False)
    assert len(fired(rolled, "stop_sign")) == 1
    stopped = run(stop_first=True)
    assert stopped[-1].progress.completion > 0.97
    assert fired(stopped, "stop_sign") == []
    states = [s.state for snap in stopped for s in snap.signals if s.kind == "stop_sign" and s.affects_ego]
    assert states[0] == "stop"
    served = states.index("off")
    assert set(states[served:]) == {"off"}  # served until passed: no second stop on the line


def test_leaving_the_road_is_a_static_collision(world):
    snapshot = world.reset(TOWN, seed=5)
    seen = [snapshot]
    for _ in range(200):
        control = VehicleControl(throttle=0.4 if snapshot.ego.speed < 5 else 0.0, steer=-1.0)
        snapshot = world.step(control)
        seen.append(snapshot)
        if snapshot.events.collision_static:
            break
    assert seen[-1].events.collision_static
    # From the right lane the kerb is near: the box leaves the road long before 3.5 m of deviation.
    assert 0.3 < seen[-1].progress.lateral_distance < 3.5
    assert seen[-1].time > 0.5


def test_sumo_places_the_ego_where_it_drove_on_the_road_and_off_it(world):
    snapshot = world.reset(TOWN, seed=5)
    half = world.config.ego.geometry.length / 2
    farthest = 0.0
    for step in range(250):
        control = VehicleControl(throttle=0.5 if snapshot.ego.speed < 8 else 0.0, steer=-0.6 if step < 15 else 0.0)
        snapshot = world.step(control)
        ego = snapshot.ego
        front = (ego.x + half * math.cos(ego.yaw), ego.y + half * math.sin(ego.yaw))
        assert math.dist(libsumo.vehicle.getPosition("ego"), front) < 0.05
        farthest = max(farthest, snapshot.progress.lateral_distance)
    assert farthest > 12.0  # off the road, beyond moveToXY's lane-match radius from the route


def test_the_world_only_reports_state_and_the_referee_judges_it(world):
    """The same drive off the road, once through the raw World (no events) and once judged (the kerb)."""
    for judged in (False, True):
        snapshot = world.reset(TOWN, seed=5) if judged else world.world.reset(TOWN, seed=5)
        seen = []
        for _ in range(100):
            control = VehicleControl(throttle=0.4 if snapshot.ego.speed < 5 else 0.0, steer=-1.0)
            snapshot = world.step(control) if judged else world.world.step(control)
            seen.append(snapshot)
        assert any(s.events.collision_static for s in seen) is judged
        if not judged:
            assert all(s.events == StepEvents() for s in seen)
            assert {s.state for snap in seen for s in snap.signals if s.kind == "stop_sign"} <= {"stop"}


def test_route_completion_advances_to_the_goal(world, follower):
    world.reset(TOWN, seed=0)
    graph = world.lane_graph
    lane = max(graph.lanes, key=graph.lengths.get)
    start = graph.route([LanePiece(lane, 5.0, 6.0)]).points[0]
    end_lane = graph.connections[lane][0].to_lane
    goal = graph.route([LanePiece(end_lane, 20.0, 21.0)]).points[0]
    snapshot = world.reset(TOWN, seed=0, route=np.array([start, goal]))
    seen = drive(world, snapshot, follower, 8.0, 600, until=lambda s: s.events.route_completed)
    along = [s.progress.distance_along for s in seen]
    assert np.all(np.diff(along) >= 0)
    assert along[0] < 1.0 and seen[-1].events.route_completed
    assert seen[-1].progress.completion > 0.99
    assert max(s.progress.lateral_distance for s in seen) < 1.5
    assert abs(world.distance_driven - world.route.length) < 12.0


def test_same_seed_reproduces_the_episode_and_another_seed_does_not(world, follower):
    def episode(seed):
        snapshot = world.reset(TOWN, seed=seed, vehicles=40, pedestrians=40)
        seen = drive(world, snapshot, follower, 6.0, 80)
        return [(s.ego.x, s.ego.y, s.vehicles.ids, s.vehicles.xy.round(6).tolist(), s.pedestrians.ids) for s in seen]

    first, again, other = episode(11), episode(11), episode(12)
    assert first == again
    assert first != other
    assert any(ids for _, _, ids, _, _ in first), "traffic should come near the ego"


def test_traffic_density_holds(world):
    world.reset(TOWN, seed=2, vehicles=30, pedestrians=20)
    for _ in range(300):
        world.step(VehicleControl(brake=1.0))
    present = libsumo.vehicle.getIDCount() - 1 + len(libsumo.simulation.getPendingVehicles())
    assert present >= 28
    assert libsumo.person.getIDCount() >= 18


def test_random_route_is_extended_as_it_runs_out(town_cache, follower):
    config = WorldConfig(cache_dir=town_cache, routes=RoutesConfig(random_route_length=60.0), route_extend_remaining=100.0)
    with refereed(World(config)) as world:
        snapshot = world.reset(TOWN, seed=4)
        first = world.route
        seen = drive(world, snapshot, follower, 8.0, 150)
        assert world.route is not first and world.route.length > first.length
        assert np.array_equal(world.route.points[: len(first.points)], first.points)
        assert not fired(seen, "route_deviation") and not fired(seen, "route_completed")


def sumo_edges(world) -> list[str]:
    edges: list[str] = []
    for lane in world.route.lanes:
        edge = world.lane_graph.edge_of.get(lane)
        if edge and not lane.startswith(":") and (not edges or edges[-1] != edge):
            edges.append(edge)
    return edges


def test_sumo_knows_where_the_ego_goes_next_as_its_route_grows(town_cache, follower):
    # NPCs yield to the ego at a junction only if SUMO knows the ego's next edge there.
    config = WorldConfig(cache_dir=town_cache, routes=RoutesConfig(random_route_length=60.0), route_extend_remaining=100.0)
    with refereed(World(config)) as world:
        snapshot = world.reset(TOWN, seed=4)
        assert list(libsumo.vehicle.getRoute("ego")) == sumo_edges(world) and len(sumo_edges(world)) >= 2
        drive(world, snapshot, follower, 8.0, 150)
        ahead = list(libsumo.vehicle.getRoute("ego"))[libsumo.vehicle.getRouteIndex("ego"):]
        assert len(sumo_edges(world)) > 2 and ahead[-1] == sumo_edges(world)[-1]


def test_blocked_and_timeout_fire_at_their_thresholds(town_cache):
    config = WorldConfig(cache_dir=town_cache, rules=RulesConfig(blocked_time=2.0, max_time=3.0))
    with refereed(World(config)) as world:
        world.reset(TOWN, seed=1)
        seen = [world.step(VehicleControl(brake=1.0)) for _ in range(35)]
    assert fired(seen, "blocked") == pytest.approx([2.0])
    assert fired(seen, "timeout") == pytest.approx([3.0])


def test_a_sumo_failure_is_a_clear_error_and_the_world_rebuilds(world):
    world.reset(TOWN, seed=1)
    libsumo.vehicle.remove("ego")  # as if SUMO had dropped it
    with pytest.raises(WorldError, match="SUMO failed while"):
        world.step(VehicleControl())
    with pytest.raises(WorldError, match="call reset"):
        world.step(VehicleControl())
    snapshot = world.reset(TOWN, seed=1)
    assert world.step(VehicleControl(throttle=0.5)).time == pytest.approx(snapshot.time + 0.1)


def test_a_bad_net_is_a_clear_error(world, tmp_path):
    bad = tmp_path / "broken.net.xml"
    bad.write_text("<net><edge id='a'")
    with pytest.raises(WorldError, match="broken.net.xml"):
        world.reset(bad, seed=0)
    world.reset(TOWN, seed=0)


def test_only_one_open_world_per_process(world, town_cache):
    world.reset(TOWN, seed=0)
    with pytest.raises(WorldError, match="one simulation per process"):
        World(WorldConfig(cache_dir=town_cache)).reset(TOWN, seed=0)
    world.step(VehicleControl())


def _rss_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_repeated_resets_do_not_leak_memory(world):
    for seed in range(8):  # warm up: town data, SUMO's own pools
        world.reset(TOWN, seed=seed, vehicles=20, pedestrians=20)
        world.step(VehicleControl())
    before = _rss_mb()
    for seed in range(25):
        world.reset(TOWN, seed=seed, vehicles=20, pedestrians=20)
        world.step(VehicleControl())
    assert _rss_mb() - before < 25.0


def test_world_config_loads_leaderboard_settings_from_plain_data():
    leaderboard = from_dict(WorldConfig, {
        "lateral_resolution": None,
        "rules": {"route_deviation_distance": 30.0, "blocked_time": 180.0, "route_timeout": True},
    })
    assert leaderboard.rules.route_deviation_distance == 30.0 and leaderboard.lateral_resolution is None
    assert route_time_limit(leaderboard.rules, 500.0) == 405.0
    with pytest.raises(ConfigError, match="blocked_time"):
        from_dict(WorldConfig, {"rules": {"blocked_time": -1.0}})


def test_npcs_see_the_mirrored_ego_and_stop_behind_it(world):
    world.reset(TOWN, seed=0)
    graph = world.lane_graph
    lane = max(graph.lanes, key=graph.lengths.get)
    route = graph.route([LanePiece(lane, 70.0, graph.lengths[lane])])
    world.reset(TOWN, seed=0, route=route)
    edge, index = lane.rsplit("_", 1)
    libsumo.route.add("follower_route", [edge])
    libsumo.vehicle.add("follower", "follower_route", departLane=index, departPos="15", departSpeed="10")
    for _ in range(150):
        snapshot = world.step(VehicleControl(brake=1.0))
    assert libsumo.vehicle.getLeader("follower")[0] == "ego"
    assert "follower" in snapshot.vehicles.ids and not snapshot.events.collision_vehicle
    k = snapshot.vehicles.ids.index("follower")
    assert snapshot.vehicles.speed[k] < 0.1
    gap = np.hypot(*(snapshot.vehicles.xy[k] - [snapshot.ego.x, snapshot.ego.y])) - (4.89 + 5.0) / 2
    assert 1.0 < gap < 5.0  # stopped at about its minGap (2.5 m) behind the ego's rear bumper
