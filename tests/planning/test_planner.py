"""The planner end to end on known cases: straight road, KF on and off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.planning import PlannerConfig, ReferencePath, plan_trajectory
from common.sim.state import EgoState

STRAIGHT = ReferencePath.from_points(np.array([[0.0, 0.0], [200.0, 0.0]]))


def ego(x=10.0, y=0.0, yaw=0.0, speed=5.0, lateral_accel=0.0) -> EgoState:
    return EgoState(x, y, yaw, speed, 0.0, 0.0, lateral_accel, 0.0, 0.0, 0.0, 0.0, 0.0, 1)


def test_straight_road_keeping_the_offset_stays_put() -> None:
    trajectory = plan_trajectory(STRAIGHT, ego(y=1.0), 0.0, 1.0)
    assert len(trajectory) == 11
    np.testing.assert_allclose(trajectory.t, np.linspace(0, 1, 11), atol=1e-12)
    np.testing.assert_allclose(trajectory.x, 10.0 + 5.0 * trajectory.t, atol=1e-9)
    np.testing.assert_allclose(trajectory.y, 1.0, atol=1e-12)
    np.testing.assert_allclose(trajectory.d, 1.0, atol=1e-12)
    np.testing.assert_allclose(trajectory.yaw, 0.0, atol=1e-12)
    np.testing.assert_allclose(trajectory.v, 5.0, atol=1e-12)
    np.testing.assert_allclose(trajectory.curvature, 0.0, atol=1e-12)


def test_braking_plan_stops_without_reversing() -> None:
    trajectory = plan_trajectory(STRAIGHT, ego(speed=1.0), -3.2, 0.0)
    assert np.all(np.diff(trajectory.s) >= 0) and trajectory.v.min() == 0.0
    assert trajectory.s[-1] == pytest.approx(10.0 + 1.0 / (2 * 3.2))


@pytest.mark.parametrize("speed, accel_lon", [(1.0, -3.2), (0.0, 0.0), (0.0, -1.0)])
def test_a_stop_holds_the_offset_so_the_plan_asks_no_speed(speed: float, accel_lon: float) -> None:
    trajectory = plan_trajectory(STRAIGHT, ego(y=1.0, speed=speed), accel_lon, -1.0)
    stopped = trajectory.t >= speed / -accel_lon if accel_lon else np.ones(len(trajectory), bool)
    assert stopped.sum() >= 7
    np.testing.assert_allclose(trajectory.v[stopped], 0.0, atol=1e-12)
    np.testing.assert_allclose(trajectory.d[stopped], trajectory.d[stopped][0], atol=1e-12)


def test_kf_limits_a_long_lateral_command_and_off_goes_all_the_way() -> None:
    on = plan_trajectory(STRAIGHT, ego(), 0.0, 3.5, PlannerConfig(feasibility=True))
    off = plan_trajectory(STRAIGHT, ego(), 0.0, 3.5, PlannerConfig(feasibility=False))
    assert on.d[-1] == pytest.approx(1.5)  # Δd_max = ½·3·1²
    assert off.d[-1] == pytest.approx(3.5)
    # The KF bounds the terminal state, not the quintic's interior: the plan peaks near 4 m/s² with it
    # (the quintic to (1.5, 3, 3) peaks at 4.1 m/s²) and near 18 m/s² without (3.5 m in 1 s).
    assert np.abs(on.lateral_accel).max() < 4.5
    assert np.abs(off.lateral_accel).max() > 3 * np.abs(on.lateral_accel).max()


def test_plan_on_a_curve_follows_the_reference() -> None:
    angles = np.linspace(-math.pi / 2, math.pi / 2, 64)
    arc = ReferencePath.from_points(np.column_stack([20 * np.cos(angles), 20 + 20 * np.sin(angles)]))
    start = arc.pose(10.0)
    trajectory = plan_trajectory(arc, ego(start.x, start.y, start.yaw, 6.0, lateral_accel=6.0**2 / 20), 0.0, 0.0)
    radii = np.hypot(trajectory.x, trajectory.y - 20)
    np.testing.assert_allclose(radii, 20.0, atol=5e-3)
    np.testing.assert_allclose(trajectory.v, 6.0, atol=1e-3)
    np.testing.assert_allclose(trajectory.curvature, 1 / 20, rtol=0.02)


def test_out_of_range_commands_are_refused_and_float32_rounding_is_clipped() -> None:
    with pytest.raises(ValueError, match="lateral_offset command"):
        plan_trajectory(STRAIGHT, ego(), 0.0, 4.0)
    with pytest.raises(ValueError, match="accel_lon command"):
        plan_trajectory(STRAIGHT, ego(), math.nan, 0.0)
    trajectory = plan_trajectory(STRAIGHT, ego(), float(np.float32(-3.2)), float(np.float32(3.5)))
    assert trajectory.d[-1] == pytest.approx(1.5)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="whole number"):
        PlannerConfig(horizon=1.0, dt=0.3)
    with pytest.raises(ValueError, match="accel_lon_range"):
        PlannerConfig(accel_lon_range=(1.0, -1.0))
