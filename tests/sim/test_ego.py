"""Known answers of the ego model: each limit shows up where the physics says it should."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.sim.ego import EgoModel, EgoModelConfig
from common.vehicle import VehicleControl

DT = 0.1
NO_LOSSES = EgoModelConfig(drag=0.0, rolling_resistance=0.0)


def drive(model: EgoModel, control: VehicleControl, seconds: float) -> list:
    return [model.step(control, DT) for _ in range(round(seconds / DT))]


def fitted_circle_radius(xy: np.ndarray) -> float:
    """Least-squares circle through the points (x² + y² = 2ax + 2by + c)."""
    design = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    a, b, c = np.linalg.lstsq(design, (xy**2).sum(axis=1), rcond=None)[0]
    return math.sqrt(c + a * a + b * b)


def test_full_throttle_reaches_the_acceleration_limit_after_the_lag() -> None:
    model = EgoModel(NO_LOSSES)
    model.reset(0.0, 0.0, 0.0)
    states = drive(model, VehicleControl(throttle=1.0), 5.0)
    tau, accel = NO_LOSSES.throttle_time_constant, NO_LOSSES.max_accel
    # Throttle follows 1 − e^(−t/τ), so v(t) = a·(t − τ(1 − e^(−t/τ))); 0.01 s substeps err by ~a·h/2.
    assert states[-1].speed == pytest.approx(accel * (5.0 - tau * (1 - math.exp(-5.0 / tau))), abs=0.03)
    assert states[-1].accel == pytest.approx(accel, rel=1e-6)
    distance = accel * (5.0**2 / 2 - tau * 5.0 + tau**2 * (1 - math.exp(-5.0 / tau)))
    assert states[-1].x == pytest.approx(distance, abs=0.15)
    assert states[-1].y == 0.0 and states[-1].yaw == 0.0 and states[-1].gear == 1


def test_drag_and_rolling_resistance_reduce_the_acceleration() -> None:
    config = EgoModelConfig()
    model = EgoModel(config)
    model.reset(0.0, 0.0, 0.0, speed=20.0)
    drive(model, VehicleControl(throttle=1.0), 2.0)
    state = model.step(VehicleControl(throttle=1.0), DT)
    expected = config.max_accel - config.rolling_resistance - config.drag * state.speed**2
    assert state.accel == pytest.approx(expected, abs=0.01)


def test_steady_turn_at_low_speed_follows_the_bicycle_radius() -> None:
    model = EgoModel(NO_LOSSES)
    model.reset(0.0, 0.0, 0.0, speed=2.0)
    steer = 0.3
    states = drive(model, VehicleControl(steer=steer), 40.0)
    wheelbase = NO_LOSSES.geometry.wheelbase
    angle = steer * NO_LOSSES.geometry.max_steer_angle
    rear_axle_radius = wheelbase / math.tan(angle)
    xy = np.array([(s.x, s.y) for s in states[30:]])
    # The box centre sits L/2 ahead of the rear axle, so it circles slightly wider than L / tan δ.
    assert fitted_circle_radius(xy) == pytest.approx(math.hypot(rear_axle_radius, wheelbase / 2), rel=2e-3)
    assert states[-1].steer_angle == pytest.approx(angle, rel=1e-9)
    assert states[-1].yaw_rate == pytest.approx(2.0 / rear_axle_radius, rel=1e-9)
    assert states[-1].speed == 2.0


def test_grip_caps_lateral_acceleration_so_a_sharp_command_turns_wider() -> None:
    model = EgoModel(NO_LOSSES)
    speed = 20.0
    model.reset(0.0, 0.0, 0.0, speed=speed)
    states = drive(model, VehicleControl(steer=1.0), 10.0)
    kinematic = speed**2 * math.tan(NO_LOSSES.geometry.max_steer_angle) / NO_LOSSES.geometry.wheelbase
    assert kinematic > 10 * NO_LOSSES.lateral_grip
    assert max(abs(s.lateral_accel) for s in states) == pytest.approx(NO_LOSSES.lateral_grip, rel=1e-9)
    xy = np.array([(s.x, s.y) for s in states[20:]])
    assert fitted_circle_radius(xy) == pytest.approx(speed**2 / NO_LOSSES.lateral_grip, rel=0.01)


def test_actuator_lag_and_steering_rate_delay_the_response() -> None:
    config = NO_LOSSES
    model = EgoModel(config)
    model.reset(0.0, 0.0, 0.0, speed=5.0)
    state = model.step(VehicleControl(throttle=1.0, steer=1.0), DT)
    assert state.throttle == pytest.approx(1 - math.exp(-DT / config.throttle_time_constant), rel=1e-9)
    assert state.steer == pytest.approx(1 - math.exp(-DT / config.steer_time_constant), rel=1e-9)
    assert state.accel < 0.6 * config.max_accel
    # The commanded 35° is out of reach in 0.1 s: the wheels turn at most max_steer_rate · dt.
    assert state.steer_angle == pytest.approx(config.max_steer_rate * DT, rel=1e-9)
    state = model.step(VehicleControl(throttle=1.0, steer=1.0), DT)
    assert state.steer_angle == pytest.approx(2 * config.max_steer_rate * DT, rel=1e-9)


def test_braking_stops_the_car_and_never_reverses_it() -> None:
    config = EgoModelConfig()
    model = EgoModel(config)
    model.reset(0.0, 0.0, 0.0, speed=5.0)
    states = drive(model, VehicleControl(brake=1.0), 3.0)
    speeds = [s.speed for s in states]
    assert min(speeds) == 0.0 and all(b <= a for a, b in zip(speeds, speeds[1:]))
    assert states[-1].gear == 0 and states[-1].accel == 0.0
    xs = [s.x for s in states]
    assert all(b >= a for a, b in zip(xs, xs[1:])) and xs[-1] == xs[-2]
    # Stopping distance is at least v²/(2·a_brake) and a lagged brake makes it longer, not shorter.
    assert xs[-1] > 5.0**2 / (2 * config.max_brake_decel)
    resting = drive(model, VehicleControl(steer=0.5), 1.0)
    assert all(s.speed == 0.0 and s.x == xs[-1] for s in resting)


def test_reset_releases_the_actuators() -> None:
    model = EgoModel()
    model.reset(1.0, 2.0, 0.5)
    drive(model, VehicleControl(throttle=1.0, steer=-1.0), 1.0)
    state = model.reset(3.0, 4.0, -1.0, speed=2.0)
    assert (state.x, state.y, state.yaw, state.speed, state.gear) == (3.0, 4.0, -1.0, 2.0, 1)
    assert state.throttle == state.steer == state.brake == state.steer_angle == 0.0
    assert model.state is state


def test_out_of_range_commands_saturate() -> None:
    wild, limited = EgoModel(), EgoModel()
    for model in (wild, limited):
        model.reset(0.0, 0.0, 0.0, speed=3.0)
    assert wild.step(VehicleControl(3.0, -7.0, 0.0), DT) == limited.step(VehicleControl(1.0, -1.0, 0.0), DT)


def test_bad_input_is_rejected_with_a_message() -> None:
    model = EgoModel()
    with pytest.raises(RuntimeError, match="reset"):
        model.step(VehicleControl(), DT)
    with pytest.raises(ValueError, match="speed"):
        model.reset(0.0, 0.0, 0.0, speed=-1.0)
    model.reset(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="dt"):
        model.step(VehicleControl(), 0.0)
    with pytest.raises(ValueError, match="NaN"):
        model.step(VehicleControl(throttle=math.nan), DT)
    with pytest.raises(ValueError, match="lateral_grip"):
        dataclasses.replace(EgoModelConfig(), lateral_grip=0.0)
    with pytest.raises(ValueError, match="drag"):
        EgoModelConfig(drag=-1.0)
