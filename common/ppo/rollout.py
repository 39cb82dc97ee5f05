"""Experience collection: a gymnasium VectorEnv driven by the policy, cut into one Segment per env.

The vector env must reset finished envs in the same step (``AutoresetMode.SAME_STEP``): the step that
ends an episode then carries the final observation and info in ``infos["final_obs"]`` /
``infos["final_info"]``, which is what the truncation bootstrap and the event tag need.
``common.ppo.vector_env.make_vector_env`` builds such an env; with ``egos_per_env=K`` its P processes each
step K egos of one town and the collector sees P·K envs, one Segment each (``env_index`` p·K + k).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from common.policy import FLAT_OBSERVATION_KEY, Policy
from common.ppo.segment import EVENTS, Segment, event_code

EPISODE_INFO_KEYS = ("route_completion", "distance_driven")
"""Numeric info entries read at each episode's end, when the env reports them, for the training log."""


def _as_dict(observations: Any) -> dict[str, np.ndarray]:
    if isinstance(observations, Mapping):
        return {key: np.asarray(value) for key, value in observations.items()}
    return {FLAT_OBSERVATION_KEY: np.asarray(observations)}


def _stack_final(final_observations: np.ndarray, rows: np.ndarray) -> Any:
    """Batch the per-env final observations (an object array) of the given env rows."""
    picked = [final_observations[i] for i in rows]
    if isinstance(picked[0], Mapping):
        return {key: np.stack([o[key] for o in picked]) for key in picked[0]}
    return np.stack(picked)


class RolloutCollector:
    """Steps ``envs`` with ``policy`` and returns one Segment of ``segment_length`` steps per env.

    The envs keep running across calls (episodes span segments); the first call resets them with
    ``seed``. Set ``policy_version`` whenever new weights are loaded into ``policy``.

    With ``reuse_buffers`` the segments' observations are views of buffers that the next ``collect``
    overwrites, for a caller done with them (encoded, copied) by then, as the actor is. A call's buffers
    hold every env's steps (283 MB for 16 envs of the compact preset), and filling fresh ones cost
    0.1-0.3 s of page faults per call on a 2-core machine, against 0.03 s for kept ones.
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        policy: Policy,
        segment_length: int,
        actor_id: str = "local",
        seed: int | None = None,
        reuse_buffers: bool = False,
    ) -> None:
        if segment_length < 1:
            raise ValueError(f"segment_length must be at least 1, got {segment_length}")
        if envs.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError("RolloutCollector needs a vector env with autoreset_mode=SAME_STEP (see make_vector_env)")
        self.envs = envs
        self.policy = policy
        self.segment_length = segment_length
        self.actor_id = actor_id
        self.seed = seed
        self.policy_version = 0
        self.env_steps = 0
        """Env steps collected so far, all envs together."""
        self._observations: Any = None
        self._reuse_buffers = reuse_buffers
        self._buffers: dict[str, np.ndarray] = {}
        self._sequence = 0
        self._episode_returns = np.zeros(envs.num_envs)
        self._episode_lengths = np.zeros(envs.num_envs, np.int64)
        self._episode_info: dict[str, list[float]] = {key: [] for key in EPISODE_INFO_KEYS}

    def collect(self) -> list[Segment]:
        num_envs, length = self.envs.num_envs, self.segment_length
        if self._observations is None:
            self._observations, _ = self.envs.reset(seed=self.seed)
        steps: dict[str, list[np.ndarray]] = {
            name: [] for name in ("unit_actions", "log_probs", "values", "rewards", "terminated", "truncated")
        }
        # Per key (N, T, ...): each env's steps are contiguous, so a segment's BEVs are a view, not a copy.
        observations: dict[str, np.ndarray] = self._buffers if self._reuse_buffers else {}
        events = np.zeros((length, num_envs), np.int8)
        truncation_values = np.zeros((length, num_envs), np.float32)
        finished: list[list[tuple[float, int, str | None]]] = [[] for _ in range(num_envs)]
        for t in range(length):
            for key, value in _as_dict(self._observations).items():
                if key not in observations:
                    observations[key] = np.empty((num_envs, length, *value.shape[1:]), value.dtype)
                observations[key][:, t] = value
            out = self.policy.act(self._observations)
            next_observations, rewards, terminated, truncated, infos = self.envs.step(out.action)
            for name, value in (
                ("unit_actions", out.unit_action),
                ("log_probs", out.log_prob),
                ("values", out.value),
                ("rewards", np.asarray(rewards, np.float32)),
                ("terminated", np.asarray(terminated, bool)),
                ("truncated", np.asarray(truncated, bool) & ~np.asarray(terminated, bool)),
            ):
                steps[name].append(value)
            self._episode_returns += rewards
            self._episode_lengths += 1
            ended = np.flatnonzero(np.asarray(terminated) | np.asarray(truncated))
            if len(ended):
                final_info = infos.get("final_info", {})
                for i in ended:
                    event = final_info["event"][i] if final_info.get("_event", np.zeros(num_envs, bool))[i] else None
                    events[t, i] = event_code(event)
                    finished[i].append((float(self._episode_returns[i]), int(self._episode_lengths[i]), event))
                    for key in EPISODE_INFO_KEYS:
                        if final_info.get(f"_{key}", np.zeros(num_envs, bool))[i]:
                            self._episode_info[key].append(float(final_info[key][i]))
                    self._episode_returns[i], self._episode_lengths[i] = 0.0, 0
                cut = np.flatnonzero(steps["truncated"][-1])
                if len(cut):
                    truncation_values[t, cut] = self.policy.predict_value(_stack_final(infos["final_obs"], cut))
            self._observations = next_observations
        bootstrap_values = self.policy.predict_value(self._observations)
        self.env_steps += length * num_envs

        stacked = {name: np.stack(values) for name, values in steps.items()}
        segments = []
        for i in range(num_envs):
            episodes = finished[i]

            def column(array: np.ndarray) -> np.ndarray:
                return np.ascontiguousarray(array[:, i])  # small per-step arrays: contiguous, wire-ready

            segments.append(
                Segment(
                    observations={key: buffer[i] for key, buffer in observations.items()},
                    unit_actions=column(stacked["unit_actions"]),
                    log_probs=column(stacked["log_probs"]),
                    values=column(stacked["values"]),
                    rewards=column(stacked["rewards"]),
                    terminated=column(stacked["terminated"]),
                    truncated=column(stacked["truncated"]),
                    events=column(events),
                    truncation_values=column(truncation_values),
                    bootstrap_value=float(bootstrap_values[i]),
                    policy_version=self.policy_version,
                    actor_id=self.actor_id,
                    env_index=i,
                    sequence=self._sequence,
                    episode_returns=np.array([e[0] for e in episodes], np.float32),
                    episode_lengths=np.array([e[1] for e in episodes], np.int64),
                    event_counts={name: sum(e[2] == name for e in episodes) for name in EVENTS},
                )
            )
        self._sequence += 1
        return segments

    def pop_episode_info(self) -> dict[str, float]:
        """Mean of each ``EPISODE_INFO_KEYS`` entry over the episodes ended since the last call; entries no
        env reported are left out. Kept here, not in the Segment, so the wire format does not change."""
        means = {key: float(np.mean(values)) for key, values in self._episode_info.items() if values}
        self._episode_info = {key: [] for key in EPISODE_INFO_KEYS}
        return means
