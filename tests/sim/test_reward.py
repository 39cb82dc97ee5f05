"""The reward terms against values worked out by hand in staged situations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.reward import (
    RewardConfig,
    compute_reward,
    desired_speed,
    hazard_pedestrian_distance,
    hazard_vehicle_distance,
    terminal_reward,
)
from common.sim.rules import RulesConfig
from tests.sim.staged import boxes, ego_state, light, snapshot

CAR = (4.5, 1.9)


def test_free_road_at_the_target_speed_earns_one():
    terms = compute_reward(snapshot(ego_state(speed=6.0)), steer=0.0, previous_steer=0.0, event=None)
    assert terms.desired_speed == 6.0
    assert terms.speed == pytest.approx(1.0) and terms.total == pytest.approx(1.0)


def test_speed_term_uses_planar_speed_and_is_not_clipped_above_v_max():
    # 3-4-5: planar speed 5 m/s, v* = 6 -> 1 - 1/6
    slow = compute_reward(snapshot(ego_state(speed=3.0, lateral_speed=4.0)), 0.0, 0.0, None)
    assert slow.speed == pytest.approx(1 - 1 / 6)
    fast = compute_reward(snapshot(ego_state(speed=9.0)), 0.0, 0.0, None)
    assert fast.speed == pytest.approx(0.5)


def test_position_and_rotation_terms():
    terms = compute_reward(snapshot(ego_state(speed=6.0), lateral_distance=1.2, heading_error=-0.3), 0.0, 0.0, None)
    assert terms.position == pytest.approx(-0.6)
    assert terms.rotation == pytest.approx(-0.3)
    assert terms.total == pytest.approx(1.0 - 0.6 - 0.3)


@pytest.mark.parametrize(("steer", "previous", "expected"), [(0.3, 0.3, 0.0), (0.305, 0.3, 0.0), (0.32, 0.3, -0.1),
                                                             (-0.2, 0.2, -0.1)])
def test_action_term_penalises_steer_jerks(steer, previous, expected):
    assert compute_reward(snapshot(), steer, previous, None).action == pytest.approx(expected)


@pytest.mark.parametrize(("distance", "expected"), [(20.0, 6.0), (9.0, 6.0 * 1 / 5), (10.5, 6.0 * 2.5 / 5),
                                                    (7.0, 0.0)])
def test_vehicle_ahead_lowers_the_desired_speed_linearly_from_d0(distance, expected):
    scene = snapshot(vehicles=boxes((distance, 0.0, 0.0, *CAR)))
    # beyond 9.5 m a vehicle is no hazard; at d the desired speed is 6 * clip(d - 8, 0, 5) / 5
    expected = 6.0 if distance > 9.5 else expected
    assert desired_speed(scene) == pytest.approx(expected)


def test_vehicle_hazard_rules_cone_and_oncoming():
    ego = ego_state()
    ahead_in_cone = boxes((8.5, 8.0, 0.0, *CAR))  # bearing 43.3 deg, 11.7 m: too far
    assert hazard_vehicle_distance(ego, ahead_in_cone) is None
    in_cone = boxes((6.0, 5.5, 0.0, *CAR))  # bearing 42.5 deg, 8.14 m
    assert hazard_vehicle_distance(ego, in_cone) == pytest.approx(math.hypot(6.0, 5.5))
    outside_cone = boxes((5.0, 5.5, 0.0, *CAR))  # bearing 47.7 deg
    assert hazard_vehicle_distance(ego, outside_cone) is None
    oncoming = boxes((9.0, 0.0, math.radians(170.0), *CAR))
    assert hazard_vehicle_distance(ego, oncoming) is None
    crossing = boxes((9.0, 0.0, math.radians(90.0), *CAR))
    assert hazard_vehicle_distance(ego, crossing) == pytest.approx(9.0)
    behind = boxes((-5.0, 0.0, 0.0, *CAR))
    assert hazard_vehicle_distance(ego, behind) is None


def test_vehicle_hazard_skips_a_non_hazard_nearer_one():
    # the nearest is behind; the next one, ahead at 9 m, is the hazard
    cars = boxes((-3.0, 0.0, 0.0, *CAR), (9.0, 0.0, 0.0, *CAR))
    assert hazard_vehicle_distance(ego_state(), cars) == pytest.approx(9.0)
    assert desired_speed(snapshot(vehicles=cars)) == pytest.approx(1.2)


def test_pedestrian_cone_narrows_with_distance_and_sidewalk_walkers_are_ignored():
    ego = ego_state()
    # at 2 m the half-angle is 162 / 2.3 = 70.4 deg
    near = 2.0
    at_60 = boxes((near * math.cos(math.radians(60)), near * math.sin(math.radians(60)), 0.0, 0.5, 0.5), on_road=True)
    assert hazard_pedestrian_distance(ego, at_60) == pytest.approx(near)
    at_75 = boxes((near * math.cos(math.radians(75)), near * math.sin(math.radians(75)), 0.0, 0.5, 0.5), on_road=True)
    assert hazard_pedestrian_distance(ego, at_75) is None
    # at 9 m the half-angle is 162 / 9.3 = 17.4 deg
    at_20 = boxes((9 * math.cos(math.radians(20)), 9 * math.sin(math.radians(20)), 0.0, 0.5, 0.5), on_road=True)
    assert hazard_pedestrian_distance(ego, at_20) is None
    straight = boxes((8.0, 0.0, 0.0, 0.5, 0.5), on_road=True)
    assert desired_speed(snapshot(pedestrians=straight)) == pytest.approx(6.0 * 2 / 5)
    sidewalk = boxes((8.0, 0.0, 0.0, 0.5, 0.5), on_road=False)
    assert desired_speed(snapshot(pedestrians=sidewalk)) == 6.0


@pytest.mark.parametrize(("state", "expected"), [("red", 6.0 * 3 / 5), ("yellow", 6.0 * 3 / 5), ("green", 6.0)])
def test_red_and_yellow_lights_lower_the_desired_speed(state, expected):
    # stop line 8 m ahead along the route: 6 * clip(8 - 5, 0, 5) / 5
    assert desired_speed(snapshot(signals=(light(8.0, state),))) == pytest.approx(expected)


def test_lights_that_do_not_concern_the_ego_or_are_far_are_ignored():
    other_lane = light(6.0, "red", affects_ego=False)
    far = light(19.0, "red")
    assert desired_speed(snapshot(signals=(other_lane, far))) == 6.0


def test_owed_stop_sign_lowers_the_desired_speed_until_served():
    owed = light(7.0, "stop", kind="stop_sign")
    served = light(7.0, "off", kind="stop_sign")
    assert desired_speed(snapshot(signals=(owed,))) == pytest.approx(2.4)
    assert desired_speed(snapshot(signals=(served,))) == 6.0


def test_a_speed_limit_under_v_max_is_the_desired_speed_on_a_free_road():
    assert desired_speed(snapshot(speed_limit=4.2)) == pytest.approx(4.2)
    assert desired_speed(snapshot(speed_limit=11.18)) == 6.0  # 25 mph (Town01/02): v_max binds


def test_desired_speed_takes_the_tightest_hazard():
    # vehicle at 9 m: 6 * 1/5 = 1.2; red light at 5.5 m: 6 * 0.5/5 = 0.6
    scene = snapshot(vehicles=boxes((9.0, 0.0, 0.0, *CAR)), signals=(light(5.5, "red"),))
    assert desired_speed(scene) == pytest.approx(0.6)


def test_stopped_behind_a_car_at_the_stop_distance_earns_full_speed_reward():
    scene = snapshot(ego_state(speed=0.0), vehicles=boxes((7.5, 0.0, 0.0, *CAR)))
    assert compute_reward(scene, 0.0, 0.0, None).speed == pytest.approx(1.0)


@pytest.mark.parametrize(("event", "expected"), [(None, 0.0), ("collision", -1 - 4.0), ("red_light", -5.0),
                                                 ("stop_sign", -5.0), ("route_deviation", -1.0), ("blocked", -1.0)])
def test_terminal_term(event, expected):
    assert terminal_reward(event, 4.0) == pytest.approx(expected)
    terms = compute_reward(snapshot(ego_state(speed=4.0)), 0.0, 0.0, event)
    assert terms.terminal == pytest.approx(expected)
    assert terms.total == pytest.approx(1 - 2 / 6 + expected)
    assert terms.as_dict()["total"] == pytest.approx(terms.total)


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="max_speed"):
        RewardConfig(max_speed=0.0)
    with pytest.raises(ValueError, match="candidate_count"):
        RewardConfig(candidate_count=0)


# --- standing where nothing asks to wait must not pay: short of a stop sign, through green lights -------

_LINE_X = 50.0
_STEP = 0.1


def _stop_sign_episode(speeds, queue_x: float | None = None, rules_config=None, light_state=None):
    """Drive a training episode along +x towards a stop line at x = 50 with the per-step ``speeds``: (rewards,
    desired speeds, the event that ended it or None). The line is a stop sign's, which the rules and the
    reward see as the world shows it ('stop' while owed, 'off' once served, gone once passed), or, with
    ``light_state`` (time -> state), a light's. A standing ego is idle as the referee judges it."""
    from common.sim.drivable import DrivableArea
    from common.sim.referee import stands_idle
    from common.sim.rules import RuleChecker, StopLine
    from common.sim.state import StepEvents

    rules = RuleChecker(rules_config or RulesConfig(), DrivableArea(np.ones((1, 1), np.uint8), (0.0, 0.0), 1.0),
                        4.89, 2.09)
    line = StopLine.at_lane_end("in", np.array([[0.0, 0.0], [_LINE_X, 0.0]]), 3.2)
    queue = boxes((queue_x, 0.0, 0.0, *CAR)) if queue_x is not None else boxes()
    x, previous = 20.0, ego_state(20.0)
    rewards, targets = [], []
    for k, speed in enumerate(speeds):
        time = (k + 1) * _STEP
        x += speed * _STEP
        ego = ego_state(x, speed=speed)
        ahead = x < _LINE_X
        if light_state is None:
            owed = rules.owes_stop("in")  # as the world reads it: the rules as they stood before this step
            sign = light(_LINE_X, "stop" if owed else "off", distance=_LINE_X - x if ahead else math.inf,
                         kind="stop_sign", affects_ego=ahead)
        else:
            sign = light(_LINE_X, light_state(time), distance=_LINE_X - x if ahead else math.inf, affects_ego=ahead)
        scene = snapshot(ego, vehicles=queue, signals=(sign,), time=time)
        events = StepEvents(collision_vehicle=rules.collisions(time, ego, queue),
                            stop_sign=rules.stop_sign(previous, ego, [line] if light_state is None else []),
                            blocked=rules.blocked(time, ego, stands_idle(scene, rules.config, RewardConfig())))
        event = events.terminal_event()
        terms = compute_reward(scene, 0.0, 0.0, event)
        rewards.append(terms.total)
        targets.append(terms.desired_speed)
        previous = ego
        if event is not None:
            return np.array(rewards), np.array(targets), event
    return np.array(rewards), np.array(targets), None


def _approach_and_stand(stand_x: float, seconds: float) -> list[float]:
    """6 m/s from x = 20, braking at 3 m/s² to stand at ``stand_x``, then standing."""
    speeds, x, speed = [], 20.0, 6.0
    while speed > 0.0:
        if stand_x - x <= speed * speed / 6.0:  # braking distance at 3 m/s²
            speed = max(speed - 3.0 * _STEP, 0.0)
        speeds.append(speed)
        x += speed * _STEP
    return speeds + [0.0] * int(seconds / _STEP)


def _discounted(rewards, gamma: float = 0.99) -> float:
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


def test_stopping_at_a_stop_sign_and_driving_on_pays_and_never_going_does_not():
    standing = _approach_and_stand(44.0, 2.0)  # the centre stands 6 m before the line: in the 8 m zone
    go = standing + [min(6.0, 0.3 * k) for k in range(1, 600)]
    rewards, targets, event = _stop_sign_episode(go)
    assert event is None  # served: neither a stop-sign run nor a blockage
    stood = len(standing) - 20
    assert targets[stood + 5] == 6.0  # the stop is served: v* is back up while it still stands ...
    assert rewards[stood + 5] == pytest.approx(0.0)  # ... so standing on earns nothing, and going does
    assert rewards[-1] == pytest.approx(1.0)

    # standing for good where the shipped policy does (18 m short) or just outside the zone (11 m short):
    # training calls it blocked after idle_time, not after Roach's 90 s, and it earns far less
    for stand_x in (32.0, 39.0):
        never = _approach_and_stand(stand_x, 80.0)
        never_rewards, _, never_event = _stop_sign_episode(never)
        assert never_event == "blocked"
        stand_start = next(k for k, v in enumerate(never) if v == 0.0)
        assert (len(never_rewards) - stand_start) * _STEP == pytest.approx(RulesConfig().idle_time, abs=0.15)
        assert never_rewards[-1] < -0.5  # R_term
        assert _discounted(never_rewards) < _discounted(rewards) - 40.0


def test_the_stop_zone_covers_the_stretch_where_a_stop_sign_lowers_the_desired_speed():
    reward = RewardConfig()
    assert RulesConfig().stop_zone_length >= reward.stop_sign_stop_distance + reward.speed_ramp


def test_standing_behind_a_queue_before_a_stop_sign_is_not_cut_short():
    # a car waits at x = 40 between the ego (standing at 32) and the line: the ego has a reason to stand
    _, _, event = _stop_sign_episode(_approach_and_stand(32.0, 60.0), queue_x=40.0)
    assert event is None


def test_the_idle_rule_is_off_where_its_time_is_none():
    rewards, _, event = _stop_sign_episode(_approach_and_stand(32.0, 80.0), rules_config=RulesConfig(idle_time=None))
    assert event is None and len(rewards) > 800
    with pytest.raises(ValueError, match="idle_time"):
        RulesConfig(idle_time=0.0)


def _cycle(red: float, green: float):
    """A light that is red for ``red`` s, then green for ``green`` s, over and over."""
    return lambda time: "red" if time % (red + green) < red else "green"


def test_standing_at_a_light_through_its_greens_is_blocked_once_the_greens_add_up_and_waiting_at_red_is_not():
    limit = RulesConfig().idle_time
    standing = _approach_and_stand(42.0, 80.0)  # 8 m before the line, where the CARLA-trained policy stood
    stand_start = next(k for k, v in enumerate(standing) if v == 0.0)
    red_for = (stand_start + 1) * _STEP + 30.0  # red from the approach on, then 30 s standing at red
    # greens of 0.7 x idle_time: the second one missed fills it, the red between them neither counts nor resets
    rewards, _, event = _stop_sign_episode(standing, light_state=_cycle(red_for, 0.7 * limit))
    assert event == "blocked"
    assert len(rewards) * _STEP == pytest.approx(red_for + 0.7 * limit + red_for + 0.3 * limit, abs=0.15)
    # red all along: waiting is what the light asks for, so only Roach's 90 s would end it
    _, _, event = _stop_sign_episode(standing[:stand_start + int(60 / _STEP)], light_state=lambda time: "red")
    assert event is None
    # going at each green, however late within it, never adds up
    go = standing[:stand_start] + ([0.0] * int(0.6 * limit / _STEP) + [1.0] * 5) * 4
    _, _, event = _stop_sign_episode(go, light_state=lambda time: "green")
    assert event is None
