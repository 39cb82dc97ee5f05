"""The tracker alone and in closed loop with the ego model and the planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import from_dict
from common.control import PidConfig, TrajectoryTracker
from common.planning import PlannerConfig, ReferencePath, Trajectory, plan_trajectory
from common.sim.ego import EgoModel
from common.sim.state import EgoState

RADIUS = 20.0


def state(x=0.0, y=0.0, yaw=0.0, speed=5.0) -> EgoState:
    return EgoState(x, y, yaw, speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1 if speed > 0 else 0)


def straight_trajectory(speed: float, y: float = 0.0, accel: float = 0.0) -> Trajectory:
    t = np.linspace(0.0, 1.0, 11)
    v = np.maximum(speed + accel * t, 0.0)
    x = speed * t + 0.5 * accel * t * t
    zeros = np.zeros_like(t)
    return Trajectory(t=t, x=x, y=np.full_like(t, y), yaw=zeros, v=v, s=x, d=zeros + y, curvature=zeros)


def test_outputs_are_in_range_and_point_the_right_way() -> None:
    tracker = TrajectoryTracker()
    left = tracker.control(state(), straight_trajectory(5.0, y=3.0))
    assert 0 < left.steer <= 1 and left.brake == 0.0
    tracker.reset()
    right = tracker.control(state(), straight_trajectory(5.0, y=-4.0))  # beside the car: full lock
    assert right.steer == -1.0
    tracker.reset()
    faster = tracker.control(state(speed=2.0), straight_trajectory(8.0, accel=3.0))
    assert faster.throttle == 1.0 and faster.brake == 0.0
    tracker.reset()
    slower = tracker.control(state(speed=10.0), straight_trajectory(4.0, accel=-3.0))
    assert slower.throttle == 0.0 and 0 < slower.brake <= 1


def test_standing_still_holds_the_brake() -> None:
    control = TrajectoryTracker().control(state(speed=0.0), straight_trajectory(0.0))
    assert control.throttle == 0.0 and control.brake == PidConfig().hold_brake


def straight_reference() -> ReferencePath:
    """100 m of road along x."""
    return ReferencePath.from_points(np.column_stack([np.arange(0.0, 100.0), np.zeros(100)]))


@pytest.mark.parametrize("accel_lon", [0.15, 0.3, 1.0])
def test_a_gentle_start_from_rest_gets_going(accel_lon) -> None:
    """The planned speed 0.2 s ahead of a start at 0.3 m/s² is under stop_speed; the plan still moves."""
    reference, model, tracker = straight_reference(), EgoModel(), TrajectoryTracker()
    ego = model.reset(10.0, 0.0, 0.0, speed=0.0)
    for _ in range(30):
        ego = model.step(tracker.control(ego, plan_trajectory(reference, ego, accel_lon, 0.0, PlannerConfig())), 0.1)
    assert 2.4 * accel_lon < ego.speed < 4.5 * accel_lon + 0.5  # 3 s at about the asked acceleration


def test_a_plan_that_stays_at_rest_holds_the_brake() -> None:
    reference = straight_reference()
    ego = EgoModel().reset(10.0, 0.0, 0.0, speed=0.0)
    for accel_lon in (-3.2, -0.5, 0.0, 0.05):
        control = TrajectoryTracker().control(ego, plan_trajectory(reference, ego, accel_lon, 0.0, PlannerConfig()))
        assert control.throttle == 0.0 and control.brake == PidConfig().hold_brake, accel_lon


def test_integral_is_clamped_and_reset_clears_it() -> None:
    config = PidConfig(speed_kp=0.1, speed_ki=1.0, speed_integral_limit=0.5)
    tracker = TrajectoryTracker(config)
    for _ in range(200):  # a speed error that is never made up
        tracker.control(state(speed=5.0), straight_trajectory(5.2))
    first = tracker.control(state(speed=5.0), straight_trajectory(5.2))
    assert tracker._longitudinal.integral == pytest.approx(0.5)
    tracker.reset()
    assert tracker._longitudinal.integral == 0.0
    assert tracker.control(state(speed=5.0), straight_trajectory(5.2)).throttle < first.throttle


def test_saturated_output_does_not_wind_up() -> None:
    tracker = TrajectoryTracker(PidConfig(speed_ki=1.0, speed_integral_limit=100.0))
    for _ in range(50):  # throttle pinned at 1 by a 20 m/s error
        tracker.control(state(speed=0.5), straight_trajectory(20.0))
    assert tracker._longitudinal.integral == 0.0


def test_config_loads_from_plain_data_and_rejects_bad_gains() -> None:
    assert from_dict(PidConfig, {"speed_ki": 0.5}) == PidConfig(speed_ki=0.5)
    with pytest.raises(ValueError, match="lateral_kp"):
        PidConfig(lateral_kp=-1.0)


def arc_points(center, start_angle, end_angle, count):
    angles = np.linspace(start_angle, end_angle, count)
    return np.column_stack([center[0] + RADIUS * np.cos(angles), center[1] + RADIUS * np.sin(angles)])


def turn_points() -> np.ndarray:
    """30 m straight, a half circle of 20 m radius to the left, 30 m straight back."""
    before = np.column_stack([np.arange(-30.0, 0.0), np.zeros(30)])
    after = np.column_stack([np.arange(0.0, -30.0, -1.0), np.full(30, 2 * RADIUS)])
    return np.vstack([before, arc_points((0, RADIUS), -math.pi / 2, math.pi / 2, 64), after])


def s_curve_points() -> np.ndarray:
    """Quarter circle left then quarter circle right, both 20 m radius, between straights."""
    before = np.column_stack([np.arange(-20.0, 0.0), np.zeros(20)])
    left = arc_points((0, RADIUS), -math.pi / 2, 0.0, 32)
    right = arc_points((2 * RADIUS, RADIUS), math.pi, math.pi / 2, 32)
    after = np.column_stack([np.arange(41.0, 60.0), np.full(19, 2 * RADIUS)])
    return np.vstack([before, left[:-1], right, after])


def drive(points, lateral_offset=0.0, feasibility=True, target_speed=6.0, steps=200):
    """Closed loop at 10 Hz: a speed-keeping command, the planner, the tracker, the ego model."""
    reference = ReferencePath.from_points(points)
    model = EgoModel()
    start = reference.pose(10.0)
    ego = model.reset(start.x, start.y, start.yaw, speed=target_speed)
    config = PlannerConfig(feasibility=feasibility)
    tracker = TrajectoryTracker()
    offsets, lateral_accels, s = [], [], None
    for _ in range(steps):
        accel_lon = float(np.clip(target_speed - ego.speed, -3.2, 3.5))
        trajectory = plan_trajectory(reference, ego, accel_lon, lateral_offset, config, s_hint=s)
        s = float(trajectory.s[0])
        ego = model.step(tracker.control(ego, trajectory), 0.1)
        frenet = reference.frenet_state(ego, s)
        offsets.append(frenet.d)
        lateral_accels.append(ego.lateral_accel)
        if frenet.s > reference.length - 15.0:
            break
    return np.array(offsets), np.array(lateral_accels), ego


@pytest.mark.parametrize("points", [turn_points(), s_curve_points()], ids=["20m_turn", "s_curve"])
def test_closed_loop_follows_curves_within_a_small_cross_track_error(points) -> None:
    offsets, lateral_accels, ego = drive(points)
    assert len(offsets) > 100  # it got round
    assert np.abs(offsets).max() < 0.35
    assert ego.speed == pytest.approx(6.0, abs=0.3)
    assert np.abs(lateral_accels).max() < 2.5  # v²/R = 1.8 m/s², plus the curvature steps


def test_without_kf_a_full_lane_change_needs_more_lateral_acceleration() -> None:
    line = np.column_stack([np.arange(0.0, 200.0), np.zeros(200)])
    offsets_on, accels_on, _ = drive(line, lateral_offset=3.5, feasibility=True, steps=50)
    offsets_off, accels_off, _ = drive(line, lateral_offset=3.5, feasibility=False, steps=50)
    assert np.abs(accels_off).max() > np.abs(accels_on).max()
    # Both arrive at the new lane centre.
    assert offsets_on[-1] == pytest.approx(3.5, abs=0.2) and offsets_off[-1] == pytest.approx(3.5, abs=0.2)
