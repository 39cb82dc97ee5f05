"""Vector envs for PPO rollouts: N copies of a gymnasium env, each in its own spawned process.

Kept apart from the rollout code so that a spawned env process imports only gymnasium and the env, not
torch and the policy.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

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
