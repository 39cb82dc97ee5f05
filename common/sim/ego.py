"""The ego vehicle's dynamics: a grip-limited kinematic bicycle driven by throttle, steer and brake.

The world steps it at 10 Hz (DESIGN.md §3). What it must get right is not tyre physics but the limits
that make a commanded path untrackable — the reason the paper's kinematic feasibility check (§III-D)
exists: actuators answer with a first-order lag, the road wheels turn at a bounded rate up to a bounded
angle, the drive and the brakes have bounded force, and the tyres give at most ``lateral_grip`` of
lateral acceleration, beyond which the car understeers (turns wider than the wheels point).

Model. The axles sit symmetrically about the box centre (``common.vehicle.VehicleGeometry``). With rear
axle speed v and road-wheel angle δ the kinematic bicycle turns with path curvature κ = tan δ / L; the
grip limit caps |κ| at ``lateral_grip`` / v². Then, in the body frame of the box centre:

    yaw_rate = v κ,    longitudinal speed = v,    lateral speed = v κ L / 2,
    dv/dt = throttle · max_accel − brake · max_brake_decel − drag · v² − rolling_resistance,

with v ≥ 0 always (no reverse gear: braking or drag at a standstill leaves the car at rest). One
``step`` integrates a 0.1 s control period in substeps of at most ``max_substep`` seconds.
"""

from __future__ import annotations

import dataclasses
import math

from common.sim.state import EgoState
from common.vehicle import VehicleControl, VehicleGeometry


@dataclasses.dataclass(frozen=True)
class EgoModelConfig:
    """Parameters of the ego model, Lincoln MKZ-like (the CARLA leaderboard ego; DESIGN.md §3)."""

    geometry: VehicleGeometry = VehicleGeometry()
    """Size, wheelbase (2.85 m) and the road-wheel angle at steer = ±1 (35°)."""
    throttle_time_constant: float = 0.2
    """First-order lag of the drive torque behind the throttle command [s]."""
    brake_time_constant: float = 0.1
    """First-order lag of the brake pressure behind the brake command [s]."""
    steer_time_constant: float = 0.1
    """First-order lag of the steering actuator behind the steer command [s]."""
    max_steer_rate: float = math.radians(60.0)
    """Fastest the road wheels turn [rad/s] (about 0.6 s from centre to full lock)."""
    max_accel: float = 3.5
    """Drive acceleration at full throttle, before drag [m/s²]."""
    max_brake_decel: float = 8.0
    """Braking deceleration at full brake [m/s²]."""
    lateral_grip: float = 7.0
    """Largest lateral acceleration the tyres sustain (about 0.7 g) [m/s²]."""
    drag: float = 2.5e-4
    """Aerodynamic drag per unit mass, ½ρ·c_d·A / m, giving a deceleration drag·v² [1/m]."""
    rolling_resistance: float = 0.1
    """Rolling-resistance deceleration while moving [m/s²]."""
    stopped_speed: float = 0.01
    """Below this speed the car counts as stopped (gear 0) [m/s]."""
    max_substep: float = 0.01
    """Longest internal integration step [s]."""

    def __post_init__(self) -> None:
        positive = {
            "throttle_time_constant": self.throttle_time_constant,
            "brake_time_constant": self.brake_time_constant,
            "steer_time_constant": self.steer_time_constant,
            "max_steer_rate": self.max_steer_rate,
            "max_accel": self.max_accel,
            "max_brake_decel": self.max_brake_decel,
            "lateral_grip": self.lateral_grip,
            "stopped_speed": self.stopped_speed,
            "max_substep": self.max_substep,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"EgoModelConfig.{name} must be a positive number, got {value}")
        for name, value in {"drag": self.drag, "rolling_resistance": self.rolling_resistance}.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"EgoModelConfig.{name} must be a non-negative number, got {value}")


class EgoModel:
    """The ego's state and its integration; ``reset`` places it, ``step`` drives it for ``dt`` seconds."""

    def __init__(self, config: EgoModelConfig = EgoModelConfig()) -> None:
        self.config = config
        self._state: EgoState | None = None

    @property
    def state(self) -> EgoState:
        if self._state is None:
            raise RuntimeError("EgoModel.reset(x, y, yaw) must be called before the state is read")
        return self._state

    def reset(self, x: float, y: float, yaw: float, speed: float = 0.0) -> EgoState:
        """Place the car with its wheels straight and every actuator released."""
        for name, value in {"x": x, "y": y, "yaw": yaw, "speed": speed}.items():
            if not math.isfinite(value):
                raise ValueError(f"EgoModel.reset: {name} must be finite, got {value}")
        if speed < 0:
            raise ValueError(f"EgoModel.reset: speed must be >= 0 (no reverse gear), got {speed}")
        self._state = EgoState(
            x=float(x), y=float(y), yaw=float(yaw), speed=float(speed), lateral_speed=0.0, accel=0.0,
            lateral_accel=0.0, yaw_rate=0.0, steer_angle=0.0, throttle=0.0, steer=0.0, brake=0.0,
            gear=1 if speed > self.config.stopped_speed else 0,
        )
        return self._state

    def step(self, control: VehicleControl, dt: float) -> EgoState:
        """Apply ``control`` (saturated into its ranges) for ``dt`` seconds and return the new state."""
        state = self.state
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"EgoModel.step: dt must be a positive number of seconds, got {dt}")
        if math.isnan(control.throttle) or math.isnan(control.steer) or math.isnan(control.brake):
            raise ValueError(f"EgoModel.step: control has a NaN channel: {control}")
        command = control.clipped()
        cfg = self.config
        wheelbase = cfg.geometry.wheelbase
        max_angle = cfg.geometry.max_steer_angle

        substeps = max(1, math.ceil(dt / cfg.max_substep - 1e-9))
        h = dt / substeps
        throttle_gain = 1.0 - math.exp(-h / cfg.throttle_time_constant)
        brake_gain = 1.0 - math.exp(-h / cfg.brake_time_constant)
        steer_gain = 1.0 - math.exp(-h / cfg.steer_time_constant)
        max_angle_change = cfg.max_steer_rate * h

        x, y, yaw, speed = state.x, state.y, state.yaw, state.speed
        throttle, brake, steer, angle = state.throttle, state.brake, state.steer, state.steer_angle
        for _ in range(substeps):
            throttle += (command.throttle - throttle) * throttle_gain
            brake += (command.brake - brake) * brake_gain
            steer += (command.steer - steer) * steer_gain
            angle += min(max(steer * max_angle - angle, -max_angle_change), max_angle_change)

            accel = throttle * cfg.max_accel - brake * cfg.max_brake_decel - cfg.drag * speed * speed
            if speed > 0.0:
                accel -= cfg.rolling_resistance
            new_speed = max(speed + accel * h, 0.0)

            mean_speed = 0.5 * (speed + new_speed)
            curvature = _path_curvature(angle, mean_speed, wheelbase, cfg.lateral_grip)
            yaw_change = mean_speed * curvature * h
            lateral_speed = mean_speed * curvature * wheelbase * 0.5
            heading = yaw + 0.5 * yaw_change
            cos_h, sin_h = math.cos(heading), math.sin(heading)
            x += (mean_speed * cos_h - lateral_speed * sin_h) * h
            y += (mean_speed * sin_h + lateral_speed * cos_h) * h
            yaw += yaw_change
            speed = new_speed

        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        curvature = _path_curvature(angle, speed, wheelbase, cfg.lateral_grip)
        yaw_rate = speed * curvature
        self._state = EgoState(
            x=x, y=y, yaw=yaw, speed=speed, lateral_speed=speed * curvature * wheelbase * 0.5,
            accel=(speed - state.speed) / dt, lateral_accel=speed * yaw_rate, yaw_rate=yaw_rate,
            steer_angle=angle, throttle=throttle, steer=steer, brake=brake,
            gear=1 if speed > cfg.stopped_speed else 0,
        )
        return self._state


def _path_curvature(steer_angle: float, speed: float, wheelbase: float, lateral_grip: float) -> float:
    """Curvature the car follows: the bicycle's tan(δ)/L, capped so speed²·|κ| ≤ lateral_grip (understeer)."""
    curvature = math.tan(steer_angle) / wheelbase
    if speed > 0.0:
        max_curvature = lateral_grip / (speed * speed)
        curvature = min(max(curvature, -max_curvature), max_curvature)
    return curvature
