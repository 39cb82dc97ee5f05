"""The ego vehicle as every stage sees it: its size, its state after a step and the control command it takes.

Shared by the planner and tracker (which must know the wheelbase and steering range to aim) and by the
world (whose ego model is driven by the same numbers). Lincoln MKZ 2017-like, the ego of Roach and of the
CARLA leaderboard.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class VehicleGeometry:
    """Size of the ego. The axles sit symmetrically about the box centre."""

    length: float = 4.89
    """Bumper to bumper [m]."""
    width: float = 2.09
    """Mirror to mirror [m]."""
    wheelbase: float = 2.85
    """Front to rear axle [m]."""
    max_steer_angle: float = math.radians(35.0)
    """Road-wheel angle reached at steer = ±1 [rad]."""

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0 and 0 < self.wheelbase < self.length):
            raise ValueError(
                f"vehicle geometry needs length > wheelbase > 0 and width > 0, got "
                f"length={self.length}, wheelbase={self.wheelbase}, width={self.width}"
            )
        if not 0 < self.max_steer_angle < math.pi / 2:
            raise ValueError(f"max_steer_angle must be in (0, pi/2) rad, got {self.max_steer_angle}")


@dataclasses.dataclass(frozen=True)
class VehicleControl:
    """One actuator command: throttle ∈ [0, 1], steer ∈ [−1, 1], brake ∈ [0, 1].

    Steer is positive to the left (counter-clockwise, like yaw in the world's x-east, y-north frame);
    CARLA's sign is the opposite.
    """

    throttle: float = 0.0
    steer: float = 0.0
    brake: float = 0.0

    def clipped(self) -> VehicleControl:
        """The same command with every channel forced into its range (NaN becomes 0)."""

        def clip(value: float, low: float, high: float) -> float:
            return 0.0 if math.isnan(value) else min(max(value, low), high)

        return VehicleControl(clip(self.throttle, 0.0, 1.0), clip(self.steer, -1.0, 1.0), clip(self.brake, 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class EgoState:
    """The ego vehicle after a step."""

    x: float
    """Box centre [m]."""
    y: float
    yaw: float
    """[rad]."""
    speed: float
    """Longitudinal speed, never negative (no reverse gear) [m/s]."""
    lateral_speed: float
    """Body-frame lateral speed, left + [m/s]."""
    accel: float
    """Longitudinal acceleration [m/s²]."""
    lateral_accel: float
    """Body-frame lateral acceleration, left + [m/s²]."""
    yaw_rate: float
    """[rad/s]."""
    steer_angle: float
    """Road-wheel angle actually reached, left + [rad]."""
    throttle: float
    """Applied (after actuator lag) throttle ∈ [0, 1]."""
    steer: float
    """Applied steer ∈ [−1, 1]."""
    brake: float
    """Applied brake ∈ [0, 1]."""
    gear: int
    """1 while moving forward, 0 when stopped."""
