"""What a PlanRLEnv step reports beside its observation and reward: how the episode ends under the
mode's rules, the infraction counters, and the info dict (``common.sim.env`` documents its keys)."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from common.planning import Trajectory
from common.sim.reward import REWARD_KEYS, RewardTerms
from common.sim.state import Snapshot, StepEvents, TerminalEvent
from common.vehicle import EgoState, VehicleControl

INFRACTION_KEYS = ("collision_vehicle", "collision_pedestrian", "collision_static", "red_light", "stop_sign",
                   "route_deviation", "blocked")
"""Counters in ``info["infractions"]``: one per StepEvents field that fired (a collision per agent)."""


def episode_end(events: StepEvents, mode: Literal["train", "eval"], steps: int, max_episode_steps: int
                ) -> tuple[bool, bool, TerminalEvent | None]:
    """(terminated, truncated, event that ended the episode) after ``steps`` steps, under the mode's rules:
    training ends on any terminal event; evaluation, as the leaderboard, on completion, deviation or
    blockage, and truncates on the route timeout; either truncates at ``max_episode_steps`` (0: never)."""
    over_time = 0 < max_episode_steps <= steps
    if mode == "train":
        event = events.terminal_event()
        return event is not None, event is None and over_time, event
    event: TerminalEvent | None = None
    if events.route_deviation:
        event = "route_deviation"
    elif events.blocked:
        event = "blocked"
    terminated = event is not None or events.route_completed
    return terminated, not terminated and (events.timeout or over_time), event


def count_infractions(counts: dict[str, int], events: StepEvents) -> None:
    """Add this step's events to ``counts`` (keyed by ``INFRACTION_KEYS``), one per agent hit."""
    for name, _ in events.fired():
        if name in counts:
            counts[name] += 1


def planned_points(trajectory: Trajectory | None, ego: EgoState, action_mode: str, samples: int) -> np.ndarray:
    """``info["trajectory"]``: (N, 4) [x, y, yaw, v] of the plan; (0, 4) in control mode."""
    if action_mode == "control":
        return np.zeros((0, 4), np.float32)
    if trajectory is None:
        # no plan yet this episode: standing where it is, so the shape is the same on every step
        return np.tile(np.array([ego.x, ego.y, ego.yaw, ego.speed], np.float32), (samples, 1))
    return np.stack([trajectory.x, trajectory.y, trajectory.yaw, trajectory.v], axis=1).astype(np.float32)


def step_info(snapshot: Snapshot, event: TerminalEvent | None, terms: RewardTerms | None, control: VehicleControl,
              fired: bool, infractions: dict[str, int], planned: np.ndarray, distance_driven: float, town: str,
              route_id: str) -> dict[str, Any]:
    """The info dict of one step (``terms`` None on reset)."""
    return {
        "event": event,
        "reward_terms": terms.as_dict() if terms is not None else dict.fromkeys(REWARD_KEYS, 0.0),
        "infractions": dict(infractions),
        "trajectory": planned,
        "control": np.array([control.throttle, control.steer, control.brake], np.float32),
        "rule_brake": fired,
        "route_completion": snapshot.progress.completion,
        "distance_along": snapshot.progress.distance_along,
        "distance_driven": distance_driven,
        "town": town,
        "route_id": route_id,
    }
