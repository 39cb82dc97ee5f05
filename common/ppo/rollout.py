"""Experience collection: a gymnasium VectorEnv driven by the policy, cut into one Segment per env.

The vector env must reset finished envs in the same step (``AutoresetMode.SAME_STEP``): the step that
ends an episode then carries the final observation and info in ``infos["final_obs"]`` /
``infos["final_info"]``, which is what the truncation bootstrap and the event tag need.
``common.ppo.vector_env.make_vector_env`` builds such an env; with ``egos_per_env=K`` its P processes each
step K egos of one town and the collector sees P·K envs, one Segment each (``env_index`` p·K + k).
Such an env is stepped process by process: the policy acts for process p's egos while the other
processes are still stepping theirs, so inference and simulation overlap instead of taking turns.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from common.policy import FLAT_OBSERVATION_KEY, Policy
from common.ppo.segment import EVENTS, Segment, event_code
from common.ppo.vector_env import ProcessVectorEnv, observation_rows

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


class _Steps:
    """One collect's per-step records, (T, N) for N envs, and each env's finished episodes."""

    def __init__(self, length: int, num_envs: int, action_shape: tuple[int, ...]) -> None:
        self.unit_actions = np.zeros((length, num_envs, *action_shape), np.float32)
        self.log_probs, self.values, self.rewards, self.truncation_values = (
            np.zeros((length, num_envs), np.float32) for _ in range(4))
        self.terminated, self.truncated = np.zeros((length, num_envs), bool), np.zeros((length, num_envs), bool)
        self.events = np.zeros((length, num_envs), np.int8)
        self.finished: list[list[tuple[float, int, str | None]]] = [[] for _ in range(num_envs)]


class _WholeEnv:
    """A vector env that steps all its envs at once, as one part (``ProcessVectorEnv``'s interface)."""

    def __init__(self, envs: gym.vector.VectorEnv) -> None:
        self.envs, self.parts = envs, [slice(0, envs.num_envs)]
        self._result: tuple | None = None

    def send_actions(self, index: int, actions: np.ndarray) -> None:
        self._result = self.envs.step(actions)

    def receive_step(self, index: int) -> tuple:
        result, self._result = self._result, None
        return result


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
        self._stepper = envs if isinstance(envs, ProcessVectorEnv) else _WholeEnv(envs)
        self._observations: list[Any] | None = None
        """The current observations of each part of the envs (``ProcessVectorEnv.parts``)."""
        self._reuse_buffers = reuse_buffers
        self._buffers: dict[str, np.ndarray] = {}
        self._sequence = 0
        self._episode_returns = np.zeros(envs.num_envs)
        self._episode_lengths = np.zeros(envs.num_envs, np.int64)
        self._episode_info: dict[str, list[float]] = {key: [] for key in EPISODE_INFO_KEYS}

    def collect(self) -> list[Segment]:
        num_envs, length = self.envs.num_envs, self.segment_length
        parts = self._stepper.parts
        if self._observations is None:
            first, _ = self.envs.reset(seed=self.seed)
            self._observations = [observation_rows(first, rows) for rows in parts]
        steps = _Steps(length, num_envs, self.envs.single_action_space.shape)
        # Per key (N, T, ...): each env's steps are contiguous, so a segment's BEVs are a view, not a copy.
        observations: dict[str, np.ndarray] = self._buffers if self._reuse_buffers else {}
        # Each part acts as soon as its own step is back, while the other parts' envs are still stepping.
        for t in range(length):
            for index, rows in enumerate(parts):
                if t:
                    self._take_step(index, t - 1, steps)
                for key, value in _as_dict(self._observations[index]).items():
                    if key not in observations:
                        observations[key] = np.empty((num_envs, length, *value.shape[1:]), value.dtype)
                    observations[key][rows, t] = value
                out = self.policy.act(self._observations[index])
                steps.unit_actions[t, rows], steps.log_probs[t, rows], steps.values[t, rows] = (
                    out.unit_action, out.log_prob, out.value)
                self._stepper.send_actions(index, out.action)
        for index in range(len(parts)):
            self._take_step(index, length - 1, steps)
        bootstrap_values = np.concatenate([self.policy.predict_value(part) for part in self._observations])
        self.env_steps += length * num_envs

        segments = []
        for i in range(num_envs):
            episodes = steps.finished[i]

            def column(array: np.ndarray) -> np.ndarray:
                return np.ascontiguousarray(array[:, i])  # small per-step arrays: contiguous, wire-ready

            segments.append(
                Segment(
                    observations={key: buffer[i] for key, buffer in observations.items()},
                    unit_actions=column(steps.unit_actions),
                    log_probs=column(steps.log_probs),
                    values=column(steps.values),
                    rewards=column(steps.rewards),
                    terminated=column(steps.terminated),
                    truncated=column(steps.truncated),
                    events=column(steps.events),
                    truncation_values=column(steps.truncation_values),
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

    def _take_step(self, index: int, t: int, steps: _Steps) -> None:
        """Record part ``index``'s step ``t`` (sent last) and keep its next observations."""
        next_observations, rewards, terminated, truncated, infos = self._stepper.receive_step(index)
        rows = self._stepper.parts[index]
        rewards = np.asarray(rewards, np.float32)
        terminated = np.asarray(terminated, bool)
        truncated = np.asarray(truncated, bool) & ~terminated
        steps.rewards[t, rows], steps.terminated[t, rows], steps.truncated[t, rows] = rewards, terminated, truncated
        self._episode_returns[rows] += rewards
        self._episode_lengths[rows] += 1
        ended = np.flatnonzero(terminated | truncated)
        if len(ended):
            final_info = infos.get("final_info", {})
            unset = np.zeros(len(rewards), bool)
            for i in ended:
                env = rows.start + i
                event = final_info["event"][i] if final_info.get("_event", unset)[i] else None
                steps.events[t, env] = event_code(event)
                steps.finished[env].append((float(self._episode_returns[env]), int(self._episode_lengths[env]), event))
                for key in EPISODE_INFO_KEYS:
                    if final_info.get(f"_{key}", unset)[i]:
                        self._episode_info[key].append(float(final_info[key][i]))
                self._episode_returns[env], self._episode_lengths[env] = 0.0, 0
            cut = np.flatnonzero(truncated)
            if len(cut):
                steps.truncation_values[t, rows.start + cut] = self.policy.predict_value(
                    _stack_final(infos["final_obs"], cut))
        self._observations[index] = next_observations

    def pop_episode_info(self) -> dict[str, float]:
        """Mean of each ``EPISODE_INFO_KEYS`` entry over the episodes ended since the last call; entries no
        env reported are left out. Kept here, not in the Segment, so the wire format does not change."""
        means = {key: float(np.mean(values)) for key, values in self._episode_info.items() if values}
        self._episode_info = {key: [] for key in EPISODE_INFO_KEYS}
        return means
