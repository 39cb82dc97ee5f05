"""Several egos in one real SUMO town: they see each other, are re-placed alone, and replay by seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.routes import LanePiece
from common.sim.referee import refereed
from common.sim.sumo.world import World, WorldConfig
from common.vehicle import VehicleControl

TOWN = "grid_small"
STAND = VehicleControl(brake=1.0)


@pytest.fixture
def world(town_cache):
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        yield world


def one_lane_routes(world, starts):
    """Routes on the town's longest lane, starting ``starts`` metres along it, 40 m long each."""
    graph = world.lane_graph
    lane = max(graph.lanes, key=graph.lengths.get)
    return [graph.route([LanePiece(lane, s, s + 40.0)]) for s in starts]


def test_egos_see_each_other_but_not_themselves(world, follower):
    world.reset(TOWN, seed=1)  # loads the town, so routes can be drawn on it
    first = world.reset_egos(TOWN, seed=1, routes=one_lane_routes(world, [5.0, 25.0]))
    assert [s.vehicles.ids for s in first] == [("ego1",), ("ego",)]
    # the one behind drives into the one standing ahead: a collision with that ego
    snapshots = first
    for _ in range(80):
        snapshots = world.step_egos([follower(snapshots[0], world.egos[0].route, 6.0), STAND])
        assert "ego" not in snapshots[0].vehicles.ids and "ego1" not in snapshots[1].vehicles.ids
        assert "ego1" in snapshots[0].vehicles.ids and "ego" in snapshots[1].vehicles.ids
        if snapshots[0].events.collided:
            break
    assert snapshots[0].events.collision_vehicle == ("ego1",)
    assert snapshots[1].events.collision_vehicle == ("ego",)  # the one hit sees it too


def test_random_routes_start_apart(world):
    first = world.reset_egos(TOWN, seed=3, vehicles=10, routes=[None] * 4)
    starts = np.array([[s.ego.x, s.ego.y] for s in first])
    gaps = [np.linalg.norm(a - b) for k, a in enumerate(starts) for b in starts[k + 1:]]
    assert min(gaps) >= world.config.ego_spacing


def test_an_ego_is_replaced_while_the_town_goes_on(world):
    world.reset_egos(TOWN, seed=2, vehicles=40, pedestrians=30, routes=[None] * 3)
    for _ in range(20):
        snapshots = world.step_egos([VehicleControl(throttle=0.3)] * 3)
    before = [s.ego for s in snapshots]
    fresh = world.replace_ego(1)
    assert math.isclose(fresh.time, 0.0) and fresh.ego.speed == 0.0
    assert fresh.progress.distance_along < 1.0 and not fresh.events.fired()
    start = np.array([fresh.ego.x, fresh.ego.y])
    assert np.linalg.norm(start - [before[1].x, before[1].y]) > 1.0
    for k in (0, 2):
        assert np.linalg.norm(start - [before[k].x, before[k].y]) >= world.config.ego_spacing
    # What the new start shows (a scan) is what the subscription reports there one step later.
    later = world.step_egos([VehicleControl(throttle=0.3), STAND, VehicleControl(throttle=0.3)])
    assert math.isclose(later[0].time, 2.1) and math.isclose(later[1].time, 0.1)
    assert fresh.vehicles.ids == later[1].vehicles.ids != snapshots[1].vehicles.ids
    assert fresh.pedestrians.ids == later[1].pedestrians.ids
    assert np.hypot(later[1].ego.x - start[0], later[1].ego.y - start[1]) < 0.5  # it stood where placed
    assert world.egos[1].distance_driven < 0.5 < world.egos[0].distance_driven


def run(world, seed):
    seen = world.reset_egos(TOWN, seed=seed, vehicles=15, pedestrians=10, routes=[None] * 2)
    for step in range(30):
        seen = world.step_egos([VehicleControl(throttle=0.4, steer=0.05 * (k + 1)) for k in range(2)])
        if step == 15:
            seen = [seen[0], world.replace_ego(1)]
    return [(s.ego.x, s.ego.y, s.vehicles.ids, tuple(s.vehicles.xy.ravel()), s.pedestrians.ids) for s in seen]


def test_a_seed_replays_the_same_town(world):
    assert run(world, 5) == run(world, 5)
    assert run(world, 5) != run(world, 6)
