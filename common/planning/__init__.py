"""Trajectory planning (paper §III-C, §III-D): reference path, Frenet motion models, KF, planner."""

from common.planning.feasibility import feasibility_check
from common.planning.frenet import longitudinal_profile, longitudinal_state, quintic_coefficients, quintic_state
from common.planning.planner import PlannerConfig, plan_trajectory
from common.planning.reference_path import FrenetState, ReferencePath, WorldState
from common.planning.trajectory import Trajectory

__all__ = [
    "FrenetState",
    "PlannerConfig",
    "ReferencePath",
    "Trajectory",
    "WorldState",
    "feasibility_check",
    "longitudinal_profile",
    "longitudinal_state",
    "quintic_coefficients",
    "quintic_state",
    "plan_trajectory",
]
