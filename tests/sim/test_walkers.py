"""Walkers and the ego in real SUMO: they wait for it rather than walk into it, and are seen where they stand."""

from __future__ import annotations

import math

import cv2
import libsumo
import numpy as np
import pytest

from common.sim.sumo.road_map import read_net
from common.sim.routes import LanePiece
from common.sim.state import Route
from common.sim.referee import refereed
from common.sim.sumo.world import World, WorldConfig
from common.sim.sumo.world_config import WalkerYieldConfig
from common.vehicle import VehicleControl


@pytest.fixture
def world(town_cache):
    with refereed(World(WorldConfig(cache_dir=town_cache))) as world:
        yield world


def _crossing_with_sidewalks(net):
    """A crossing with a sidewalk edge at each end: (crossing edge, from sidewalk edge, to sidewalk edge)."""
    for crossing in net.getEdges():
        if crossing.getFunction() != "crossing":
            continue
        before = [e for w in crossing.getIncoming() for e in w.getIncoming() if e.getFunction() == ""]
        after = [e for w in crossing.getOutgoing() for e in w.getOutgoing() if e.getFunction() == ""]
        if before and after and before[0].getID() != after[0].getID():
            return crossing, before[0], after[0]
    raise AssertionError("the town has no crossing between two sidewalks")


def _leaving_over(crossing, net, past: float) -> Route:
    """A straight route out of the crossing's junction whose first point (the ego's centre) is ``past``
    metres beyond the crossing's middle, so the ego's body stands across the crossing."""
    shape = np.asarray(crossing.getLanes()[0].getShape())
    middle = shape.mean(axis=0)
    along = (shape[-1] - shape[0]) / np.linalg.norm(shape[-1] - shape[0])
    heading = np.array([-along[1], along[0]])
    junction = np.asarray(net.getNode(crossing.getID()[1:].rsplit("_", 1)[0]).getCoord())
    if np.dot(middle - junction, heading) < 0:
        heading = -heading  # away from the junction's centre
    return Route(points=middle + (past + np.arange(0.0, 40.0, 1.0))[:, None] * heading, lanes=())


def test_walkers_wait_for_an_ego_standing_across_their_crossing(world):
    world.reset("grid_two_lane", seed=0)
    net = read_net(world.town.net_path)
    crossing, start, goal = _crossing_with_sidewalks(net)
    # SUMO itself keeps walkers off a crossing while a car's front stands on it, but it places the ego at
    # its front bumper, so not while only the ego's body stands across the crossing.
    world.reset("grid_two_lane", seed=0, route=_leaving_over(crossing, net, past=1.5))
    assert not libsumo.vehicle.getLaneID("ego").startswith(":"), "the ego's front should be past the junction"
    for k in range(6):  # a group waiting at the kerb, as at a pedestrian green
        name = f"w{k}"
        stages = libsumo.simulation.findIntermodalRoute(start.getID(), goal.getID(),
                                                        departPos=max(start.getLength() - 1.0 - k, 0.0))
        libsumo.person.add(name, start.getID(), max(start.getLength() - 1.0 - k, 0.0))
        for stage in stages:
            libsumo.person.appendStage(name, stage)
    hits, crossed = [], set()
    for k in range(600):  # 25 s standing across the crossing, then 35 s driving off
        control = VehicleControl(brake=1.0) if k < 250 else VehicleControl(throttle=0.5)
        snapshot = world.step(control)
        hits += snapshot.events.collision_pedestrian
        on_crossing = {name for name in libsumo.person.getIDList() if libsumo.person.getRoadID(name) == crossing.getID()}
        if k < 250:
            assert not on_crossing, "a walker stepped onto the crossing the ego stands across"
        crossed |= on_crossing
    assert hits == []
    assert crossed, "once the ego has gone the walkers should cross"


def _walking_area_point_on_a_car_lane(world) -> np.ndarray:
    """A point well inside a walking area that is also well inside a car lane (imported towns have such)."""
    net = read_net(world.town.net_path)
    road = world._data.road_surface
    for edge in net.getEdges():
        if edge.getFunction() != "walkingarea":
            continue
        outline = np.asarray(edge.getLanes()[0].getShape(), dtype=np.float32)
        low, high = outline.min(axis=0), outline.max(axis=0)
        xs, ys = np.meshgrid(np.arange(low[0], high[0], 0.2), np.arange(low[1], high[1], 0.2))
        points = np.stack([xs.ravel(), ys.ravel()], axis=1)
        depth = np.array([cv2.pointPolygonTest(outline, (float(x), float(y)), True) for x, y in points])
        # deep in the car lane too: the old rule also took in walkers 0.5 m onto the road off walkways
        deep = road.contains(points + [0.6, 0.0]) & road.contains(points - [0.6, 0.0]) & \
            road.contains(points + [0.0, 0.6]) & road.contains(points - [0.0, 0.6])
        candidates = points[(depth > 0.5) & road.contains(points) & deep]
        if len(candidates):
            return candidates[0]
    pytest.skip("no walking area of this town overlaps a car lane")


def test_a_walker_on_a_walking_area_over_a_car_lane_is_on_the_road(world):
    world.reset("curvy_grid", seed=0)
    point = _walking_area_point_on_a_car_lane(world)
    graph = world.lane_graph
    lane = min((lane for lane in graph.lanes if not lane.startswith(":") and graph.lengths[lane] > 20.0),
               key=lambda lane: np.linalg.norm(graph.shapes[lane][0] - point))
    world.reset("curvy_grid", seed=0, route=graph.route([LanePiece(lane, 0.0, 20.0)]))
    world.hold_pedestrian("standing", float(point[0]), float(point[1]))
    snapshot = world.step(VehicleControl(brake=1.0))
    assert libsumo.person.getRoadID("standing").startswith(":")  # SUMO files it under the walking area
    k = snapshot.pedestrians.ids.index("standing")
    assert snapshot.pedestrians.on_road[k]


def test_the_first_snapshot_after_reset_shows_the_spawned_traffic(world):
    snapshot = world.reset("grid_two_lane", seed=0, vehicles=120, pedestrians=120)
    assert math.isclose(snapshot.time, 0.0)
    assert len(snapshot.vehicles) > 0 and len(snapshot.pedestrians) > 0


def test_a_walker_that_gave_up_waiting_for_a_standing_ego_does_not_walk_into_it(town_cache):
    # The ego's centre short of the crossing's middle and its body over the crossing: walkers at the far
    # kerb stand ahead of its centre and wait for it, while the ego (say, its emergency brake) waits too.
    # Walkers used to give in after max_wait and walk across the crossing through the ego's body.
    config = WorldConfig(cache_dir=town_cache, walkers=WalkerYieldConfig(max_wait=3.0))
    with refereed(World(config)) as world:
        world.reset("grid_two_lane", seed=0)
        net = read_net(world.town.net_path)
        crossing, start, goal = _crossing_with_sidewalks(net)
        world.reset("grid_two_lane", seed=0, route=_leaving_over(crossing, net, past=-1.5))
        waiting = [f"w{k}" for k in range(4)]
        for k, name in enumerate(waiting):
            stages = libsumo.simulation.findIntermodalRoute(start.getID(), goal.getID(),
                                                            departPos=max(start.getLength() - 1.0 - k, 0.0))
            libsumo.person.add(name, start.getID(), max(start.getLength() - 1.0 - k, 0.0))
            for stage in stages:
                libsumo.person.appendStage(name, stage)
        hits = []
        for _ in range(300):  # 30 s standing, ten times max_wait
            hits += world.step(VehicleControl(brake=1.0)).events.collision_pedestrian
        assert hits == []
        assert set(waiting) - set(libsumo.person.getIDList()), \
            "the walkers ahead that waited max_wait for the standing ego should have gone round it (out of the town)"
