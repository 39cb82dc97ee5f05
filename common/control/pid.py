"""PID tracking of a planned trajectory: throttle, steer and brake for the next control period.

The paper tracks its trajectories with a PID controller (§III-A) without giving its form; ours:

- Lateral: aim at the point of the trajectory ``lookahead`` metres from the box centre (further at
  speed). α is the angle between the centre's direction of motion and the direction to that point;
  the circle through both has curvature κ = 2·sin α / l. The proportional term is the road-wheel
  angle that makes the centre drive that circle, scaled by ``lateral_kp`` (1 = pure pursuit, which
  follows a circle exactly in steady state); integral and derivative act on the curvature error.
- Longitudinal: a PID on the speed error toward the planned speed ``speed_lookahead`` seconds ahead
  (the actuators lag), plus the planned acceleration as feedforward; the result is a desired
  acceleration, mapped to throttle or brake by the nominal full-throttle and full-brake accelerations.

Both integrals are clamped (anti-windup) and frozen while the output is saturated in the direction
the error pushes. ``reset`` clears them for a new episode.
"""

from __future__ import annotations

import dataclasses
import math

from common.planning.trajectory import Trajectory
from common.vehicle import EgoState
from common.vehicle import VehicleControl, VehicleGeometry


@dataclasses.dataclass(frozen=True)
class PidConfig:
    """Settings of the trajectory tracker; every gain of both loops is here."""

    lateral_kp: float = 1.0
    """Multiple of the pure-pursuit road-wheel angle (1 = pure pursuit) [–]."""
    lateral_ki: float = 0.3
    """Road-wheel angle per integrated curvature error (pursuit curvature − yaw rate / speed) [rad·m/s]."""
    lateral_kd: float = 0.0
    """Road-wheel angle per rate of the curvature error [rad·m·s]."""
    lateral_integral_limit: float = 0.5
    """Largest magnitude of the integrated curvature error (anti-windup) [s/m]."""
    speed_kp: float = 1.5
    """Desired acceleration per speed error [1/s]."""
    speed_ki: float = 0.3
    """Desired acceleration per integrated speed error [1/s²]."""
    speed_kd: float = 0.0
    """Desired acceleration per rate of the speed error [–]."""
    speed_integral_limit: float = 3.0
    """Largest magnitude of the integrated speed error (anti-windup) [m]."""
    lookahead_min: float = 4.0
    """Distance from the box centre to the aim point at low speed [m]."""
    lookahead_time: float = 0.6
    """Aim-point distance grows as speed × this [s]."""
    speed_lookahead: float = 0.2
    """Track the planned speed this far ahead in time, to make up for actuator lag [s]."""
    accel_feedforward: float = 1.0
    """Share of the planned acceleration fed forward into the desired acceleration [–]."""
    full_throttle_accel: float = 3.5
    """Acceleration the tracker expects at throttle 1 [m/s²]."""
    full_brake_decel: float = 8.0
    """Deceleration the tracker expects at brake 1 [m/s²]."""
    coast_decel: float = 0.15
    """Deceleration of drag and rolling resistance the throttle makes up for [m/s²]."""
    stop_speed: float = 0.1
    """A plan whose speeds all stay below this, with the ego below it too, means "stand still": hold the
    brake [m/s]."""
    hold_brake: float = 0.5
    """Brake held while standing still [0, 1]."""

    def __post_init__(self) -> None:
        positive = ("lookahead_min", "full_throttle_accel", "full_brake_decel", "stop_speed")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PidConfig.{name} must be a positive number, got {value}")
        gains = ("lateral_kp", "lateral_ki", "lateral_kd", "lateral_integral_limit",
                 "speed_kp", "speed_ki", "speed_kd", "speed_integral_limit")
        for name in gains + ("lookahead_time", "speed_lookahead", "accel_feedforward", "coast_decel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"PidConfig.{name} must be a non-negative number, got {value}")
        if not 0 <= self.hold_brake <= 1:
            raise ValueError(f"PidConfig.hold_brake must be in [0, 1], got {self.hold_brake}")


class _Pid:
    """The I and D state of one PID loop (the caller shapes the P term), clamped and frozen at saturation."""

    def __init__(self, ki: float, kd: float, integral_limit: float) -> None:
        self.ki, self.kd, self.integral_limit = ki, kd, integral_limit
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.previous_error: float | None = None

    def update(self, error: float, dt: float, proportional: float, low: float, high: float) -> float:
        """Output clipped to [low, high]; ``proportional`` is the P term (the caller may shape it)."""
        derivative = 0.0 if self.previous_error is None else (error - self.previous_error) / dt
        self.previous_error = error
        integral = min(max(self.integral + error * dt, -self.integral_limit), self.integral_limit)
        output = proportional + self.ki * integral + self.kd * derivative
        # Anti-windup: keep the old integral when the output saturates and the error pushes further.
        if (output > high and error > 0) or (output < low and error < 0):
            output = proportional + self.ki * self.integral + self.kd * derivative
        else:
            self.integral = integral
        return min(max(output, low), high)


class TrajectoryTracker:
    """Turns (ego state, planned trajectory) into a VehicleControl, once per control period."""

    def __init__(self, config: PidConfig = PidConfig(), geometry: VehicleGeometry = VehicleGeometry(),
                 dt: float = 0.1) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"TrajectoryTracker dt must be positive seconds, got {dt}")
        self.config = config
        self.geometry = geometry
        self.dt = dt
        """Control period the derivative and integral terms assume [s]."""
        self._lateral = _Pid(config.lateral_ki, config.lateral_kd, config.lateral_integral_limit)
        self._longitudinal = _Pid(config.speed_ki, config.speed_kd, config.speed_integral_limit)

    def reset(self) -> None:
        """Forget the integrals and previous errors (a new episode)."""
        self._lateral.reset()
        self._longitudinal.reset()

    def control(self, ego: EgoState, trajectory: Trajectory) -> VehicleControl:
        cfg = self.config
        times = trajectory.t.tolist()
        speeds = trajectory.v.tolist()
        steer = self._steer(ego, trajectory.x.tolist(), trajectory.y.tolist(), trajectory.yaw.tolist())

        # Longitudinal: planned speed and acceleration a little ahead, by linear interpolation in t.
        t_ahead = min(cfg.speed_lookahead, times[-1])
        index = 0
        while index < len(times) - 2 and times[index + 1] < t_ahead:
            index += 1
        if len(times) > 1:
            span = times[index + 1] - times[index]
            planned_accel = (speeds[index + 1] - speeds[index]) / span
            target_speed = speeds[index] + planned_accel * (t_ahead - times[index])
        else:
            planned_accel, target_speed = 0.0, speeds[0]
        # The whole plan decides, not its speed at t_ahead: from rest, any acceleration under
        # stop_speed / speed_lookahead (0.5 m/s²) plans less than stop_speed there, and holding the brake
        # on it made a gentle start impossible: a policy asking for 0.2 m/s² at a green light stood for good.
        if max(speeds) < cfg.stop_speed and ego.speed < cfg.stop_speed:
            self._longitudinal.reset()
            return VehicleControl(throttle=0.0, steer=steer, brake=cfg.hold_brake)
        error = target_speed - ego.speed
        feedforward = cfg.accel_feedforward * planned_accel + (cfg.coast_decel if target_speed > 0 else 0.0)
        accel = self._longitudinal.update(
            error, self.dt, cfg.speed_kp * error + feedforward, -cfg.full_brake_decel, cfg.full_throttle_accel
        )
        if accel >= 0.0:
            return VehicleControl(throttle=accel / cfg.full_throttle_accel, steer=steer, brake=0.0)
        return VehicleControl(throttle=0.0, steer=steer, brake=-accel / cfg.full_brake_decel)

    def _steer(self, ego: EgoState, xs: list[float], ys: list[float], yaws: list[float]) -> float:
        """Steer ∈ [−1, 1] toward the aim point: pure pursuit of the box centre, PID on the aim angle."""
        cfg = self.config
        wheelbase = self.geometry.wheelbase
        lookahead = max(cfg.lookahead_min, cfg.lookahead_time * ego.speed)

        # The first sample at least `lookahead` from the centre, interpolated back onto that circle;
        # past the trajectory's end, the point straight on along its last heading.
        aim = None
        previous = (xs[0] - ego.x, ys[0] - ego.y)
        if math.hypot(*previous) < lookahead:
            for x, y in zip(xs[1:], ys[1:]):
                current = (x - ego.x, y - ego.y)
                if math.hypot(*current) >= lookahead:
                    aim = _circle_crossing(previous, current, lookahead)
                    break
                previous = current
        else:
            aim = previous
        if aim is None:
            far = 2.0 * lookahead
            aim = _circle_crossing(
                previous, (previous[0] + far * math.cos(yaws[-1]), previous[1] + far * math.sin(yaws[-1])), lookahead
            )
        # α: from the centre's direction of motion (heading plus its sideslip) to the aim point.
        course = ego.yaw + (math.atan2(ego.lateral_speed, ego.speed) if ego.speed > 0.1 else 0.0)
        cos_course, sin_course = math.cos(course), math.sin(course)
        forward = aim[0] * cos_course + aim[1] * sin_course
        left = aim[1] * cos_course - aim[0] * sin_course
        alpha = math.atan2(left, forward)
        # The centre circles with curvature κ_c through the aim point; its rear axle on radius
        # sqrt(1/κ_c² − (L/2)²), which sets the road-wheel angle tan δ = L / that radius.
        half_chord = min(abs(wheelbase * math.sin(alpha) / math.hypot(forward, left)), 0.99)
        pursuit_angle = math.copysign(math.atan(2.0 * half_chord / math.sqrt(1.0 - half_chord * half_chord)), alpha)
        # I and D act on the curvature error, which is 0 when the car turns as the pursuit asks (also in
        # a steady turn) and stays positive where the wheels lag or the tyres slide (understeer).
        path_curvature = ego.yaw_rate / ego.speed if ego.speed > 0.5 else math.tan(ego.steer_angle) / wheelbase
        curvature_error = 2.0 * math.sin(alpha) / math.hypot(forward, left) - path_curvature
        max_angle = self.geometry.max_steer_angle
        angle = self._lateral.update(curvature_error, self.dt, cfg.lateral_kp * pursuit_angle, -max_angle, max_angle)
        return angle / max_angle


def _circle_crossing(inside: tuple[float, float], outside: tuple[float, float], radius: float) -> tuple[float, float]:
    """Point where the segment from ``inside`` to ``outside`` (relative to the centre) meets the circle."""
    dx, dy = outside[0] - inside[0], outside[1] - inside[1]
    a = dx * dx + dy * dy
    if a == 0.0:
        return outside
    b = inside[0] * dx + inside[1] * dy
    c = inside[0] * inside[0] + inside[1] * inside[1] - radius * radius
    fraction = (-b + math.sqrt(max(b * b - a * c, 0.0))) / a
    return inside[0] + fraction * dx, inside[1] + fraction * dy
