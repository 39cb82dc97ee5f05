"""The reference line: fit, robustness to awkward waypoints, and world ⇄ Frenet round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.planning import ReferencePath
from common.sim.state import EgoState

RADIUS = 20.0


def circle_arc(radius: float = RADIUS, sweep: float = math.pi, count: int = 64) -> np.ndarray:
    angles = np.linspace(-math.pi / 2, -math.pi / 2 + sweep, count)
    return np.column_stack([radius * np.cos(angles), radius + radius * np.sin(angles)])


def s_curve() -> np.ndarray:
    first = circle_arc(sweep=math.pi / 2, count=32)
    angles = np.linspace(math.pi, math.pi / 2, 32)
    second = np.column_stack([40 + RADIUS * np.cos(angles), RADIUS + RADIUS * np.sin(angles)])
    return np.vstack([first, second[1:]])


ARC = ReferencePath.from_points(circle_arc())
S_CURVE = ReferencePath.from_points(s_curve())


def test_straight_line_known_answers() -> None:
    line = ReferencePath.from_points(np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert line.length == pytest.approx(10.0)
    assert line.pose(4.0) == pytest.approx((4.0, 0.0, 0.0, 0.0, 0.0))
    assert line.to_frenet(3.0, 2.0, 5.0, 1.0, 0.5, -0.5) == pytest.approx((3.0, 2.0, 5.0, 1.0, 0.5, -0.5))
    # Beyond the ends the line goes straight on.
    assert line.to_frenet(14.0, -1.0)[:2] == pytest.approx((14.0, -1.0))
    assert line.to_frenet(-2.0, 1.0)[:2] == pytest.approx((-2.0, 1.0))


def test_circle_has_the_circles_length_curvature_and_heading() -> None:
    assert ARC.length == pytest.approx(math.pi * RADIUS, rel=1e-4)
    for s in np.linspace(3.0, ARC.length - 3.0, 20):
        pose = ARC.pose(s)
        assert pose.curvature == pytest.approx(1 / RADIUS, rel=0.01)
        assert pose.yaw == pytest.approx(math.atan2(math.sin(s / RADIUS), math.cos(s / RADIUS)), abs=2e-3)
        assert math.hypot(pose.x, pose.y - RADIUS) == pytest.approx(RADIUS, abs=2e-3)


def test_centre_line_driving_on_a_curve_has_no_lateral_acceleration() -> None:
    # The paper's plain rotation would give d̈ = v²/R here; the exact Frenet kinematics give 0.
    s = 10.0
    pose = ARC.pose(s)
    speed = 6.0
    vx, vy = speed * math.cos(pose.yaw), speed * math.sin(pose.yaw)
    ax, ay = -speed**2 / RADIUS * math.sin(pose.yaw), speed**2 / RADIUS * math.cos(pose.yaw)
    state = ARC.to_frenet(pose.x, pose.y, vx, vy, ax, ay)
    assert state == pytest.approx((s, 0.0, speed, 0.0, 0.0, 0.0), abs=0.02)


@pytest.mark.parametrize(
    "points",
    [
        [[0, 0], [1, 0], [1, 0], [1.0001, 0], [1.02, 0.001], [2, 0], [3, 0], [3, 0]],  # duplicates, near-duplicates
        [[0, 0], [30, 0], [30, 30]],  # sparse right-angle corner
        [[0, 0], [5, 0], [5.001, 5], [0, 5]],  # two right-angle corners: a U-turn 5 m wide
    ],
)
def test_awkward_waypoints_give_a_finite_bounded_line_near_the_points(points) -> None:
    points = np.array(points, dtype=float)
    path = ReferencePath.from_points(points)
    poses = np.array([path.pose(s) for s in np.linspace(0.0, path.length, 400)])
    assert np.isfinite(poses).all()
    assert np.abs(poses[:, 4]).max() < 10.0  # no blow-up: a 1 m-spaced right-angle corner needs ~3 /m
    # The line stays near the waypoint polyline and passes close to every waypoint.
    for point in points:
        assert np.min(np.hypot(*(poses[:, :2] - point).T)) < 0.6


def test_a_reversal_stays_finite() -> None:
    path = ReferencePath.from_points(np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 0.01]]))
    assert np.isfinite([path.pose(s) for s in np.linspace(-1.0, path.length + 1.0, 500)]).all()
    assert math.isfinite(path.project(10.5, 0.0))


@pytest.mark.parametrize("points", [[[1.0, 2.0]], [[1.0, 2.0], [1.0, 2.0]], np.zeros((0, 2))])
def test_fewer_than_two_distinct_points_is_a_clear_error(points) -> None:
    with pytest.raises(ValueError, match="at least 2 distinct points"):
        ReferencePath.from_points(np.array(points, dtype=float))


def test_bad_arrays_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        ReferencePath.from_points(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        ReferencePath.from_points(np.array([[0.0, 0.0], [math.nan, 1.0]]))


paths = st.sampled_from([ARC, S_CURVE])
speeds = st.floats(-8.0, 8.0)


@settings(max_examples=300, deadline=None)
@given(paths, st.floats(0.05, 0.95), st.floats(-3.5, 3.5), st.floats(0.5, 15.0), speeds, speeds, speeds)
def test_frenet_to_world_to_frenet_round_trip(path, fraction, d, s_dot, d_dot, s_ddot, d_ddot) -> None:
    s = fraction * path.length
    point = path.to_world(s, d, s_dot, d_dot, s_ddot, d_ddot)
    pose = path.pose(s)
    assert math.hypot(point.x - pose.x, point.y - pose.y) == pytest.approx(abs(d), abs=1e-9)
    # Velocity and acceleration back from the world: rebuild them from speed, yaw and curvature.
    vx, vy = point.speed * math.cos(point.yaw), point.speed * math.sin(point.yaw)
    state = path.to_frenet(point.x, point.y, vx, vy)
    assert state.s == pytest.approx(s, abs=1e-6)
    assert state.d == pytest.approx(d, abs=1e-6)
    assert state.s_dot == pytest.approx(s_dot, abs=1e-6)
    assert state.d_dot == pytest.approx(d_dot, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(paths, st.floats(0.05, 0.95), st.floats(-3.5, 3.5), st.floats(0.0, 2 * math.pi),
       st.floats(0.0, 12.0), st.floats(-1.0, 1.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0))
def test_world_to_frenet_to_world_round_trip(path, fraction, offset, yaw, speed, lateral_speed, accel, lateral_accel):
    pose = path.pose(fraction * path.length)
    x, y = pose.x - offset * math.sin(pose.yaw), pose.y + offset * math.cos(pose.yaw)
    ego = EgoState(x, y, yaw, speed, lateral_speed, accel, lateral_accel, 0.0, 0.0, 0.0, 0.0, 0.0, 1)
    state = path.frenet_state(ego)
    assert state.d == pytest.approx(offset, abs=1e-6)
    point = path.to_world(*state)
    assert (point.x, point.y) == pytest.approx((x, y), abs=1e-6)
    assert point.speed == pytest.approx(math.hypot(speed, lateral_speed), abs=1e-6)
    if point.speed > 0.1:
        heading = yaw + math.atan2(lateral_speed, speed)
        assert math.cos(point.yaw - heading) == pytest.approx(1.0, abs=1e-9)
        # Path curvature of the moving point: (v × a) / |v|³ in world axes.
        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        vx, vy = speed * cos_yaw - lateral_speed * sin_yaw, speed * sin_yaw + lateral_speed * cos_yaw
        ax, ay = accel * cos_yaw - lateral_accel * sin_yaw, accel * sin_yaw + lateral_accel * cos_yaw
        assert point.curvature == pytest.approx((vx * ay - vy * ax) / point.speed**3, rel=1e-6, abs=1e-6)


def test_s_hint_search_finds_the_same_point_and_falls_back_when_far() -> None:
    pose = S_CURVE.pose(30.0)
    assert S_CURVE.project(pose.x + 0.3, pose.y, s_hint=28.0) == pytest.approx(S_CURVE.project(pose.x + 0.3, pose.y))
    assert S_CURVE.project(pose.x, pose.y, s_hint=2.0) == pytest.approx(30.0, abs=1e-6)


def chord_polygon(radius: float, chord: float, sweep: float = math.pi / 2) -> np.ndarray:
    """An arc as netconvert writes it: vertices every ``chord`` metres, then route points every metre."""
    from common.polyline import resample

    angles = np.linspace(0.0, sweep, int(round(sweep * radius / chord)) + 1)
    return resample(np.column_stack([radius * np.cos(angles), radius * np.sin(angles)]), 1.0)


@pytest.mark.parametrize("chord", [2.0, 5.0, 10.0])
def test_route_points_on_the_chords_of_an_arc_give_the_arcs_curvature(chord) -> None:
    # Fitted as given, 1 m points along 2 m chords of a 20 m arc swung between -0.08 and 0.18 1/m,
    # and a car driving the arc exactly read lateral accelerations of up to 4.7 m/s² at 6 m/s.
    path = ReferencePath.from_points(chord_polygon(RADIUS, chord))
    speed = 6.0
    for s in np.linspace(chord, path.length - chord, 60):
        pose = path.pose(s)
        assert pose.curvature == pytest.approx(1 / RADIUS, abs=0.006 if chord < 10 else 0.01)
        angle = math.atan2(pose.y, pose.x)  # where the true arc is, and a car on it at 6 m/s
        x, y = RADIUS * math.cos(angle), RADIUS * math.sin(angle)
        vx, vy = -speed * math.sin(angle), speed * math.cos(angle)
        ax, ay = -speed**2 / RADIUS * math.cos(angle), -speed**2 / RADIUS * math.sin(angle)
        assert abs(path.to_frenet(x, y, vx, vy, ax, ay).d_ddot) < 0.25


def test_a_straight_road_stays_straight_up_to_the_curve_it_meets() -> None:
    arc = chord_polygon(RADIUS, 2.0)
    points = np.vstack([np.column_stack([np.full(60, RADIUS), np.linspace(-60.0, -1.0, 60)]), arc])
    path = ReferencePath.from_points(points)
    for s in np.linspace(1.0, 55.0, 30):
        pose = path.pose(s)
        assert abs(pose.x - RADIUS) < 1e-3 and abs(pose.curvature) < 1e-3
