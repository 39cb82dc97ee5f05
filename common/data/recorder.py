"""Drive one episode of PlanRLEnv with an expert and record every step into an episode file.

Two experts, both acting inside the env's process (the scripted one reads the env's privileged state):
- ``ScriptedExpert``: common.sim.scripted.ScriptedDriver on the env's snapshot and route;
- ``PolicyExpert``: a learned policy, deterministic (the Beta mode) or sampled, which also reports its
  value, its Beta parameters and the encoder features the heads read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from common.data.episode_file import EpisodeWriter, ego_frame


class ScriptedExpert:
    def __init__(self, env) -> None:
        from common.sim.scripted import ScriptedDriver

        self.env = env
        self.driver = ScriptedDriver(geometry=env.ego_geometry)
        self.action_mode = env.config.action_mode

    def reset(self, seed: int) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.driver.act(self.env.snapshot, self.env.route, self.action_mode), {}


class PolicyExpert:
    """A Policy acting on one observation at a time; the trunk's output is caught on its way to the heads."""

    def __init__(self, policy, sample: bool) -> None:
        self.policy = policy
        self.sample = sample
        self._features = None
        policy.trunk.register_forward_hook(self._catch)

    def _catch(self, module, inputs, output) -> None:
        self._features = output

    def reset(self, seed: int) -> None:
        import torch

        torch.manual_seed(seed)  # sampled actions repeat for the same seed

    def act(self, observation: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        import torch

        from common.policy import beta as beta_dist

        policy = self.policy
        with torch.inference_mode():
            alpha, beta, value = policy({key: value[None] for key, value in observation.items()})
            unit = beta_dist.sample(alpha, beta) if self.sample else beta_dist.mode(alpha, beta)
            action = beta_dist.to_action(unit, policy.action_low, policy.action_high)
        extra = {
            "value": value[0].float().numpy(),
            "beta_alpha": alpha[0].float().numpy(),
            "beta_beta": beta[0].float().numpy(),
            "features": self._features[0].float().numpy(),
        }
        return action[0].numpy().astype(np.float32), extra


def record_episode(env, expert, path: Path, seed: int, attributes: dict[str, Any],
                   reset_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Drive one episode (to its end, or the env's ``max_episode_steps``) into ``path``; returns its record:
    steps, return, the ending event, infractions, and in evaluation mode the leaderboard route record."""
    observation, info = env.reset(seed=seed, options=reset_options)
    expert.reset(seed)
    total, steps = 0.0, 0
    with EpisodeWriter(path) as writer:
        while True:
            ego = env.snapshot.ego
            action, extra = expert.act(observation)
            next_observation, reward, terminated, truncated, info = env.step(action)
            writer.append({
                "bev": observation["bev"],
                "measurements": observation["measurements"],
                "action": action,
                "trajectory": ego_frame(info["trajectory"], ego.x, ego.y, ego.yaw),
                "control": info["control"],
                "ego_pose": np.array([ego.x, ego.y, ego.yaw], np.float32),
                "speed": np.float32(ego.speed),
                "reward": np.float32(reward),
                "route_progress": np.float32(info["route_completion"]),
                "event": info["event"] or "",
                **extra,
            })
            total += reward
            steps += 1
            observation = next_observation
            if terminated or truncated:
                break
        record: dict[str, Any] = {
            "steps": steps,
            "return": total,
            "event": info["event"] or "",
            "terminated": bool(terminated),
            "route_completion": float(info["route_completion"]),
            "distance_driven": float(info["distance_driven"]),
            "infractions": dict(info["infractions"]),
        }
        if "route_record" in info:  # as planrl evaluate writes it
            from common.sim.metrics import record_to_dict

            record["route_record"] = record_to_dict(info["route_record"], flat=False)
        writer.finish({
            **attributes,
            "town": info["town"],
            "route_id": info["route_id"],
            "seed": seed,
            "action_mode": env.config.action_mode,
            "trajectory_times": np.asarray(env.planner_config.sample_times, np.float32)
            if env.config.action_mode == "plan" else np.zeros(0, np.float32),
            "record": record,
        })
    return record
