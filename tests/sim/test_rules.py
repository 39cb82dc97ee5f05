"""Rule geometry and scoring with hand-worked numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.drivable import DrivableArea
from common.sim.metrics import RouteRecorder, summarize
from common.sim.rules import (
    RouteTracker,
    RuleChecker,
    RulesConfig,
    box_corners,
    box_corners_one,
    boxes_overlap,
    segments_cross,
)
from common.sim.state import Boxes, EgoState, Route, RouteProgress, Snapshot, StepEvents
from tests.sim.staged import boxes, ego_state


def test_oriented_boxes_overlap_by_separating_axes():
    ego = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)[0]
    others = box_corners(np.array([3.9, 4.1, 0.0, 4.0]), np.array([0.0, 0.0, 1.9, 2.5]),
                         np.array([0.0, 0.0, 0.0, math.pi / 4]), 4.0, 2.0)
    # 3.9 m ahead: 0.1 m overlap; 4.1 m: a gap; 1.9 m to the side: overlap; rotated 45° at (4, 2.5): the
    # bounding boxes overlap, but the rotated box's own axis separates them (0.48 m)
    assert boxes_overlap(ego, others).tolist() == [True, False, True, False]
    assert boxes_overlap(ego, np.zeros((0, 4, 2))).shape == (0,)


def test_box_corners_go_front_left_rear_left_rear_right_front_right():
    # heading 90°: forward is +y, left is -x
    assert np.allclose(box_corners(1.0, 2.0, math.pi / 2, 4.0, 2.0)[0], [[0, 4], [0, 0], [2, 0], [2, 4]])
    assert np.allclose(box_corners_one(1.0, 2.0, math.pi / 2, 4.0, 2.0), [[0, 4], [0, 0], [2, 0], [2, 4]])
    rng = np.random.default_rng(0)
    x, y, yaw, length, width = rng.normal(size=(5, 6))
    assert np.allclose(box_corners(x, y, yaw, length, width),
                       [box_corners_one(*box) for box in zip(x, y, yaw, length, width)])


def test_collisions_find_a_long_vehicle_touching_by_its_end_and_not_the_agents_beside_it():
    rules = RuleChecker(RulesConfig(), DrivableArea(np.ones((1, 1), np.uint8), (0.0, 0.0), 1.0), 4.0, 2.0)
    ego = ego_state()
    # b0: a 16 m trailer whose rear end reaches 0.1 m into the ego's nose: its centre lies 9.9 m ahead, further
    # than a car's reach; b1: a car 0.2 m clear beside the ego; b2: a car 30 m away
    others = boxes((9.9, 0.0, 0.0, 16.0, 2.5), (0.0, 2.2, 0.0, 4.0, 2.0), (30.0, 0.0, 0.0, 4.0, 2.0))
    assert rules.collisions(1.0, ego, others) == ("b0",)
    assert rules.collisions(1.1, ego, others) == ()  # the same contact is not a new collision


def test_training_counts_a_walker_passed_within_its_drawn_box_as_hit_and_evaluation_does_not():
    area = DrivableArea(np.ones((1, 1), np.uint8), (0.0, 0.0), 1.0)
    training = RuleChecker(RulesConfig(), area, 4.0, 2.0)
    evaluation = RuleChecker(RulesConfig(pedestrian_box_scale=None), area, 4.0, 2.0)
    # 0.5 x 0.5 m walkers beside the ego's flank (half-width 1 m): b0's own edge is 0.35 m clear, but drawn
    # 1.6 m wide (twice its size, at least 0.8 m each side of its centre) it reaches 0.2 m into the ego;
    # b1 stays 1.15 m clear even drawn
    walkers = boxes((0.0, 1.6, 0.0, 0.5, 0.5), (0.0, 2.95, 0.0, 0.5, 0.5))
    assert training.pedestrian_collisions(1.0, ego_state(), walkers) == ("b0",)
    assert evaluation.pedestrian_collisions(1.0, ego_state(), walkers) == ()
    with pytest.raises(ValueError, match="pedestrian_box_scale"):
        RulesConfig(pedestrian_box_scale=0.0)


def test_segments_cross():
    assert segments_cross((0, -1), (0, 1), (-1, 0), (1, 0))
    assert not segments_cross((0, 0.5), (0, 1), (-1, 0), (1, 0))


def test_route_tracker_measures_progress_lateral_and_heading():
    points = np.stack([np.arange(0.0, 101.0), np.zeros(101)], axis=1)
    tracker = RouteTracker(Route(points, ("a",), (100.0,)), window=40.0)
    progress = tracker.update(10.5, 2.0, 0.1)
    assert progress.distance_along == pytest.approx(10.5)
    assert progress.lateral_distance == pytest.approx(2.0)
    assert progress.heading_error == pytest.approx(0.1)
    assert tracker.update(5.0, 0.0, 0.0).distance_along == pytest.approx(10.0)  # never goes back much
    assert tracker.update(80.0, 0.0, 0.0).distance_along <= 51.0  # cannot jump beyond the window


def _snapshot(time, completion, **events):
    ego = EgoState(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    return Snapshot(time, ego, Boxes.empty(), Boxes.empty(), (), StepEvents(**events), RouteProgress(0, completion, 0, 0))


def test_records_name_towns_not_map_paths_and_log_infractions_where_they_happened():
    from common.sim.metrics import town_label

    assert town_label("/data/carla/maps/xodr/Town03_pre0910.xodr") == "Town03_pre0910"
    assert town_label("grid_small") == "grid_small" and town_label("nets/a.net.xml") == "a"
    recorder = RouteRecorder("r", "/data/Town01.xodr", 100.0)
    recorder.add(_snapshot(1.5, 0.1, collision_vehicle=("v7",), red_light=True))
    recorder.add(_snapshot(2.0, 0.2, blocked=True))
    record = recorder.record()
    assert record.town == "Town01" and record.ended_by == "blocked"
    assert [(i.kind, i.time, i.actor) for i in record.infractions] == [
        ("collisions_vehicle", 1.5, "v7"), ("red_lights", 1.5, ""), ("blocked", 2.0, "")]


def test_route_record_and_suite_summary_known_answers():
    clean = RouteRecorder("a", "t", 1000.0)
    clean.add(_snapshot(50.0, 1.0, route_completed=True))
    messy = RouteRecorder("b", "t", 1000.0)
    messy.add(_snapshot(1.0, 0.2, collision_vehicle=("v1",), red_light=True))
    messy.add(_snapshot(2.0, 0.5, collision_pedestrian=("p1",)))
    messy.add(_snapshot(3.0, 0.5, blocked=True))
    a, b = clean.record(), messy.record()
    assert (a.route_completion, a.infraction_penalty, a.driving_score, a.success) == (100.0, 1.0, 100.0, True)
    assert b.infraction_penalty == pytest.approx(0.6 * 0.7 * 0.5)
    assert b.driving_score == pytest.approx(50.0 * 0.21)
    assert not b.success and b.km_driven == pytest.approx(0.5)
    summary = summarize([a, b])
    assert summary.success_rate == 50.0
    assert summary.driving_score == pytest.approx((100.0 + 10.5) / 2)
    assert summary.collisions_vehicle_per_km == pytest.approx(1 / 1.5)
    assert summary.red_lights_per_km == pytest.approx(1 / 1.5)
    assert summary.agent_blocked_per_km == pytest.approx(1 / 1.5)
    assert summary.collisions_others_per_km == 0.0


def test_leaderboard_deviation_counts_distance_driven_off_route():
    from common.sim.drivable import DrivableArea
    from common.sim.rules import RuleChecker, RulesConfig

    area = DrivableArea(np.ones((1, 1), np.uint8), (0.0, 0.0), 1.0)
    rules = RuleChecker(RulesConfig(route_deviation_distance=30.0, off_route_distance=15.0), area, 4.89, 2.09)
    far = RouteProgress(0.0, 0.0, 20.0, 0.0)
    near = RouteProgress(0.0, 0.0, 5.0, 0.0)
    # route of 100 m: 30 m off route (beyond 15 m) is allowed, more is a deviation
    fired = [rules.deviation(far if k % 2 == 0 else near, 1.0, 100.0) for k in range(62)]
    assert fired.index(True) == 60 and sum(fired) == 1
    strict = RuleChecker(RulesConfig(route_deviation_distance=3.5), area, 4.89, 2.09)
    assert [strict.deviation(RouteProgress(0, 0, d, 0), 1.0, 100.0) for d in (3.0, 3.6, 3.7, 1.0, 4.0)] == [
        False, True, False, False, True]


def _stop_rules():
    from common.sim.drivable import DrivableArea
    from common.sim.rules import RuleChecker, RulesConfig, StopLine

    area = DrivableArea(np.ones((1, 1), np.uint8), (0.0, 0.0), 1.0)
    line = StopLine.at_lane_end("in", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.2)  # line at x = 50, driving +x
    return RuleChecker(RulesConfig(), area, 4.89, 2.09), line


def _drive_through(rules, line, xs, speeds):
    """Owed state before each step and whether the stop sign fired, for the ego centre at ``xs``."""
    states, ran = [], []
    previous = EgoState(xs[0], 0, 0, speeds[0], 0, 0, 0, 0, 0, 0, 0, 0, 0)
    for x, speed in zip(xs[1:], speeds[1:]):
        states.append(rules.owes_stop("in"))
        ego = EgoState(x, 0, 0, speed, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        ran.append(rules.stop_sign(previous, ego, [line]))
        previous = ego
    return states, ran


def test_a_served_stop_stays_served_until_the_line_is_approached_anew():
    rules, line = _stop_rules()
    # the centre stands 5 m before the line (the reward's d0), then drives on: the front (2.45 m ahead of
    # the centre) crosses at x = 47.55, the centre at x = 50; Signal.distance is measured from the centre
    xs = [30.0, 40.0, 45.0, 45.0, 46.0, 47.0, 47.6, 48.5, 49.5, 50.5, 55.0, 60.0]
    speeds = [6.0, 5.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 3.0, 5.0]
    states, ran = _drive_through(rules, line, xs, speeds)
    assert states == [True, True, False, False, False, False, False, False, False, False, False]
    assert not any(ran)
    # a new approach from beyond the zone (a looping route) owes the stop again, and running it fires
    states, ran = _drive_through(rules, line, [20.0, 30.0, 45.0, 49.0, 51.0], [6.0, 6.0, 6.0, 6.0, 6.0])
    assert states == [False, True, True, True]
    assert ran == [False, False, False, True]
    # once the line is no longer near, its stop is forgotten
    rules.stop_sign(EgoState(51.0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0, 0, 0), EgoState(52.0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0, 0, 0), [])
    assert rules.owes_stop("in")


@pytest.mark.parametrize("idle_time", [10.0, None])
def test_in_sumo_standing_short_of_a_stop_sign_is_blocked_after_the_idle_time(town_cache, idle_time):
    from common.sim.referee import refereed
    from common.sim.rules import RulesConfig
    from common.sim.sumo.world import World, WorldConfig
    from common.vehicle import VehicleControl
    from tests.sim.test_world import TOWN, approach_route, lines_with_room

    rules = RulesConfig(idle_time=idle_time)
    with refereed(World(WorldConfig(cache_dir=town_cache, rules=rules))) as world:
        world.reset(TOWN, seed=0)
        _, stop = lines_with_room(world, "stop_sign")[0]
        snapshot = world.reset(TOWN, seed=0, route=approach_route(world, stop, before=25.0))
        (sign,) = [s for s in snapshot.signals if s.kind == "stop_sign" and s.affects_ego]
        assert 15.0 < sign.distance < 30.0 and sign.state == "stop"  # where the shipped policy stands for good
        blocked_at = None
        while blocked_at is None and snapshot.time < 40.0:
            snapshot = world.step(VehicleControl(brake=1.0))
            blocked_at = snapshot.time if snapshot.events.blocked else None
    if idle_time is None:
        assert blocked_at is None  # only Roach's 90 s blockage is left
    else:
        assert blocked_at == pytest.approx(idle_time, abs=0.15)
