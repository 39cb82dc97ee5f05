"""A planned trajectory: what the planner hands the tracker (and the BEV or a recorder may draw)."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Samples at a fixed time step over the planning horizon, the first at t = 0 (the ego now).

    Every array has the same length N = horizon / dt + 1.
    """

    t: np.ndarray
    """Time from now [s]."""
    x: np.ndarray
    """World position [m]."""
    y: np.ndarray
    yaw: np.ndarray
    """Direction of motion (the reference heading where it stands still) [rad]."""
    v: np.ndarray
    """Speed [m/s]."""
    s: np.ndarray
    """Arc length along the reference path [m]."""
    d: np.ndarray
    """Lateral offset from the reference path, left + [m]."""
    curvature: np.ndarray
    """Curvature of the planned path, left + [1/m]."""

    def __len__(self) -> int:
        return len(self.t)

    @property
    def lateral_accel(self) -> np.ndarray:
        """Planned centripetal acceleration v²·κ [m/s²]."""
        return self.v * self.v * self.curvature
