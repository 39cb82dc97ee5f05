"""Experience collection: a gymnasium VectorEnv driven by the policy, cut into one Segment per env.

The vector env must reset finished envs in the same step (``AutoresetMode.SAME_STEP``): the step that
ends an episode then carries the final observation and info in ``infos["final_obs"]`` /
``infos["final_info"]``, which is what the truncation bootstrap and the event tag need.
``make_vector_env`` builds such an env (in processes started with "spawn", or in-process for debugging).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from common.policy import FLAT_OBSERVATION_KEY, Policy
from common.ppo.segment import EVENTS, Segment, event_code

PLANRL_ENV_MODULE = "common.sim.env"
"""Importing it registers the PlanRL/... env ids (needed inside freshly spawned env processes)."""


@dataclasses.dataclass(frozen=True)
class EnvFactory:
    """A picklable ``gym.make(env_id, **kwargs)`` for env processes.

    ``env_id`` may be "module:Namespace/Name-vN" (gymnasium imports the module first); a bare "PlanRL/…"
    id imports ``common.sim.env``, where PlanRL's envs register themselves.
    """

    env_id: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __call__(self) -> gym.Env:
        if ":" not in self.env_id and self.env_id.startswith("PlanRL/") and self.env_id not in gym.registry:
            importlib.import_module(PLANRL_ENV_MODULE)
        return gym.make(self.env_id, **dict(self.kwargs))


def make_vector_env(
    env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None, asynchronous: bool = True
) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``env_id`` (each in its own spawned process when ``asynchronous``)."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    factories = [EnvFactory(env_id, dict(env_kwargs or {}))] * num_envs
    if asynchronous:
        return gym.vector.AsyncVectorEnv(factories, context="spawn", autoreset_mode=AutoresetMode.SAME_STEP)
    return gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.SAME_STEP)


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
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        policy: Policy,
        segment_length: int,
        actor_id: str = "local",
        seed: int | None = None,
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
        self._sequence = 0
        self._episode_returns = np.zeros(envs.num_envs)
        self._episode_lengths = np.zeros(envs.num_envs, np.int64)

    def collect(self) -> list[Segment]:
        num_envs, length = self.envs.num_envs, self.segment_length
        if self._observations is None:
            self._observations, _ = self.envs.reset(seed=self.seed)
        steps: dict[str, list[np.ndarray]] = {
            name: [] for name in ("unit_actions", "log_probs", "values", "rewards", "terminated", "truncated")
        }
        observations: list[dict[str, np.ndarray]] = []
        events = np.zeros((length, num_envs), np.int8)
        truncation_values = np.zeros((length, num_envs), np.float32)
        finished: list[list[tuple[float, int, str | None]]] = [[] for _ in range(num_envs)]
        for t in range(length):
            observations.append({k: v.copy() for k, v in _as_dict(self._observations).items()})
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
                    self._episode_returns[i], self._episode_lengths[i] = 0.0, 0
                cut = np.flatnonzero(steps["truncated"][-1])
                if len(cut):
                    truncation_values[t, cut] = self.policy.predict_value(_stack_final(infos["final_obs"], cut))
            self._observations = next_observations
        bootstrap_values = self.policy.predict_value(self._observations)
        self.env_steps += length * num_envs

        stacked = {name: np.stack(values) for name, values in steps.items()}
        keys = observations[0].keys()
        stacked_observations = {key: np.stack([o[key] for o in observations]) for key in keys}
        segments = []
        for i in range(num_envs):
            episodes = finished[i]
            segments.append(
                Segment(
                    observations={key: stacked_observations[key][:, i] for key in keys},
                    unit_actions=stacked["unit_actions"][:, i],
                    log_probs=stacked["log_probs"][:, i],
                    values=stacked["values"][:, i],
                    rewards=stacked["rewards"][:, i],
                    terminated=stacked["terminated"][:, i],
                    truncated=stacked["truncated"][:, i],
                    events=events[:, i].copy(),
                    truncation_values=truncation_values[:, i].copy(),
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
