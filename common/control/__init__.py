"""Low-level control: tracking a planned trajectory with PID loops (throttle, steer, brake)."""

from common.control.pid import PidConfig, TrajectoryTracker

__all__ = ["PidConfig", "TrajectoryTracker"]
