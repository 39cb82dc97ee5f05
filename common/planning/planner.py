"""From the policy's command to a trajectory: scaling, Frenet projection, KF, polynomials, sampling.

Paper §III-B (command ranges), §III-C (trajectory in the Frenet frame) and §III-D (feasibility check),
in the order one control step runs them; DESIGN.md §2.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from common.planning.feasibility import feasibility_check
from common.planning.frenet import longitudinal_state, quintic_coefficients, quintic_state
from common.planning.reference_path import ReferencePath
from common.planning.trajectory import Trajectory
from common.vehicle import EgoState

_RANGE_SLACK = 1e-5
"""Commands this far outside their range are clipped (float32 actions round the bounds), not refused."""


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Settings of the trajectory planner (paper §III-B to §III-D; DESIGN.md §2)."""

    horizon: float = 1.0
    """Planning horizon T of both polynomials [s] (§III-C)."""
    dt: float = 0.1
    """Time between trajectory samples [s]."""
    lat_acc_max: float = 3.0
    """Lateral acceleration bound |d̈_max| of the feasibility check [m/s²] (§III-D)."""
    feasibility: bool = True
    """Apply the feasibility check; off is the "Ours w/o KF" ablation: terminal state (a_lat, 0, 0)."""
    accel_lon_range: tuple[float, float] = (-3.2, 3.5)
    """Range of the longitudinal acceleration command a_lon [m/s²] (§III-B)."""
    lateral_offset_range: tuple[float, float] = (-3.5, 3.5)
    """Range of the target lateral offset command a_lat [m] (§III-B)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"PlannerConfig.horizon must be positive seconds, got {self.horizon}")
        if not (math.isfinite(self.dt) and 0 < self.dt <= self.horizon):
            raise ValueError(f"PlannerConfig.dt must be in (0, horizon={self.horizon}] s, got {self.dt}")
        steps = self.horizon / self.dt
        if abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"PlannerConfig.horizon {self.horizon} s is not a whole number of dt {self.dt} s")
        if not (math.isfinite(self.lat_acc_max) and self.lat_acc_max > 0):
            raise ValueError(f"PlannerConfig.lat_acc_max must be positive m/s², got {self.lat_acc_max}")
        for name in ("accel_lon_range", "lateral_offset_range"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(f"PlannerConfig.{name} must be (low, high) with low < high, got {(low, high)}")

    @functools.cached_property
    def sample_times(self) -> tuple[float, ...]:
        """t of the trajectory samples: 0, dt, ..., horizon."""
        return tuple(k * self.dt for k in range(round(self.horizon / self.dt) + 1))


def _checked(value: float, bounds: tuple[float, float], name: str) -> float:
    low, high = bounds
    if not low - _RANGE_SLACK <= value <= high + _RANGE_SLACK:  # NaN fails this too
        raise ValueError(f"{name} command {value} is outside its range [{low}, {high}]")
    return min(max(value, low), high)


def plan_trajectory(
    reference: ReferencePath,
    ego: EgoState,
    accel_lon: float,
    lateral_offset: float,
    config: PlannerConfig = PlannerConfig(),
    s_hint: float | None = None,
) -> Trajectory:
    """The trajectory over the horizon for the command (a_lon [m/s²], a_lat [m]) from the ego's state.

    ``s_hint`` (e.g. the previous trajectory's s[0]) narrows the nearest-point search on long routes.
    """
    accel_lon = _checked(accel_lon, config.accel_lon_range, "accel_lon")
    lateral_offset = _checked(lateral_offset, config.lateral_offset_range, "lateral_offset")
    start = reference.frenet_state(ego, s_hint)
    horizon = config.horizon
    if config.feasibility:
        terminal = feasibility_check(start.d, start.d_dot, lateral_offset, horizon, config.lat_acc_max)
    else:
        terminal = (lateral_offset, 0.0, 0.0)
    coefficients = quintic_coefficients((start.d, start.d_dot, start.d_ddot), terminal, horizon)
    # A car cannot move sideways on the spot: once the longitudinal profile has stopped, the offset holds.
    # Otherwise a stop planned while steering back asks for the lateral speed alone, and the controller
    # creeps forward at it (about 0.2 m/s) instead of standing.
    stop_time = math.inf
    if accel_lon < 0.0:
        stop_time = max(start.s_dot, 0.0) / -accel_lon
    elif accel_lon == 0.0 and start.s_dot <= 0.0:
        stop_time = 0.0
    held = quintic_state(coefficients, stop_time) if stop_time < horizon else None

    flat: list[float] = []  # one flat list and one array conversion: the cheapest way to 8 arrays
    to_world = reference.to_world
    for t in config.sample_times:
        s, s_dot = longitudinal_state(start.s, start.s_dot, accel_lon, t)
        if held is not None and t >= stop_time:
            d, d_dot, d_ddot = held[0], 0.0, 0.0
        else:
            d, d_dot, d_ddot = quintic_state(coefficients, t)
        point = to_world(s, d, s_dot, d_dot, accel_lon if s_dot > 0.0 else 0.0, d_ddot)
        flat += (t, point.x, point.y, point.yaw, point.speed, s, d, point.curvature)
    t, x, y, yaw, v, s, d, curvature = np.array(flat, dtype=float).reshape(-1, 8).T
    return Trajectory(t=t, x=x, y=y, yaw=yaw, v=v, s=s, d=d, curvature=curvature)
