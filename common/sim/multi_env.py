"""TownVectorEnv: K learning egos in one SUMO town, as a gymnasium vector env (training only).

    envs = gymnasium.make_vec("PlanRL/Town-v0", num_envs=8, vectorization_mode="vector_entry_point",
                              towns=["grid_two_lane"], vehicles=[80, 81], pedestrians=[80, 81])

One process, one SUMO town (``common.sim.sumo.world``), ``num_envs`` egos in it. Each ego is a ``PlanRLEnv``
of its own (``PlanRLEnv.sharing``): its own route, rules, reward, BEV history, planner, PID and episode,
with the observation, action, reward and info of PlanRLEnv's docstring; the other egos are vehicles in
its BEV and its rules. A step plans and controls every ego, moves the town once, has each ego's
snapshot judged by its referee (``common.sim.referee``), then observes each. ``backend`` gives another
world than SUMO's (the tests' fake world).

Autoreset is gymnasium 1.x's ``AutoresetMode.SAME_STEP``: the step that ends an ego's episode returns
the first observation of its next one, with the last observation and info in ``infos["final_obs"]`` and
``infos["final_info"]`` (masks ``_final_obs``/``_final_info``); its reward, terminated and truncated are
those of the ending step. The ego is re-placed on a new random route away from the others while the
town goes on (``World.replace_ego``). Once ``EnvConfig.episodes_per_town`` episodes have ended in a town,
or it has run ``EnvConfig.town_steps`` steps, SUMO restarts with a newly drawn town and traffic: the egos
whose episodes had not ended are truncated on that step (their ``final_obs`` is that step's observation,
so a truncation bootstrap stays right).

``reset(seed=s)`` draws the town, traffic counts and SUMO seed from a generator seeded with ``s`` (then
from the same generator at each restart); ``options={"town": name}`` fixes the town until the next reset.
Evaluation keeps one ego per town (``PlanRLEnv``), as the benchmarks define it: ``mode="eval"`` is refused.
A SUMO failure raises WorldError from ``step``; the next ``reset`` starts afresh.

Speed (``python -m benchmarks.bench_env --egos 1 4 8 16``): SUMO's step costs about the same for one ego
or sixteen, so the world's share per ego falls from ~11-13 ms to ~3 ms (K = 8, loaded 2-core machine),
and no ego waits for a SUMO restart. What stays per ego is per-ego work: its ``moveToXY`` into SUMO
(~0.4 ms), its rules, its BEV (~1.3 ms: its own crop of the town raster and its own agents and history),
planner and PID (~0.3 ms together). None of it is batched over the egos: the raster shares nothing but
the town raster (already shared), and planner plus PID are under 5 % of an ego step, so one call over
K egos could not gain measurably. Policy inference is batched over all slots by the rollout collector.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from common.config import from_dict, to_dict
from common.sim.backend import WorldBackend
from common.sim.bev import BevMap
from common.sim.env import EnvConfig, PlanRLEnv
from common.sim.env_start import env_world, start_training


class TownVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` egos driving one shared town; the module docstring is its documentation."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP, *,
                 backend: WorldBackend | None = None, **settings: Any) -> None:
        """``settings`` override fields of ``config``, as for ``PlanRLEnv`` (``make_vec`` passes them);
        ``backend``: the world the egos share, as for ``PlanRLEnv`` (None: SUMO's)."""
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if AutoresetMode(autoreset_mode) != AutoresetMode.SAME_STEP:
            raise ValueError(f"TownVectorEnv resets egos in the same step only (AutoresetMode.SAME_STEP), got "
                             f"{autoreset_mode}")
        settings.pop("render_mode", None)  # nothing to draw for a town of several egos
        config = config or EnvConfig()
        if settings:
            config = from_dict(EnvConfig, {**to_dict(config), **settings})
        if config.mode != "train":
            raise ValueError("a town shared by several egos is for training; evaluate with PlanRLEnv, one ego per town")
        self.config = config
        self.num_envs = num_envs
        self.world = env_world(config, backend)  # judged by one referee per ego
        bev_maps: dict[str, BevMap] = {}
        self.egos = [PlanRLEnv.sharing(config, self.world.ego(k), bev_maps) for k in range(num_envs)]
        self.single_observation_space = self.egos[0].observation_space
        self.single_action_space = self.egos[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self.town = ""
        self.episodes_in_town = 0
        self.steps_in_town = 0
        self.town_restarts = 0
        """SUMO starts since construction (the first one included)."""
        self.timings: dict[str, float] = {"restart": 0.0, "replace": 0.0}
        """Seconds spent starting towns and re-placing egos; per-ego phases are in each ``egos[k].timings``."""
        self._fixed_town: str | None = None
        self._observations = create_empty_array(self.single_observation_space, num_envs)
        self._np_random, _ = seeding.np_random(None)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._np_random, _ = seeding.np_random(seed)
        self._fixed_town = (options or {}).get("town")
        observations, infos = self._start_town()
        return self._batch(observations), self._vector_info(infos)

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != (self.num_envs, *self.single_action_space.shape):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), one row per ego, got {actions.shape}")
        if not self.town:
            raise RuntimeError("TownVectorEnv.step() called before reset()")
        planned = [ego.act(action) for ego, action in zip(self.egos, actions)]
        started = time.perf_counter()
        snapshots = self.world.step_egos([control for control, _ in planned])
        share = (time.perf_counter() - started) / self.num_envs
        results = []
        for ego, snapshot, (control, fired) in zip(self.egos, snapshots, planned):
            ego.timings["world"] += share
            results.append(ego.finish_step(snapshot, control, fired))
        observations = [result[0] for result in results]
        rewards = np.array([result[1] for result in results], np.float64)
        terminated = np.array([result[2] for result in results], bool)
        truncated = np.array([result[3] for result in results], bool)
        infos = [result[4] for result in results]
        ended = terminated | truncated
        self.episodes_in_town += int(ended.sum())
        self.steps_in_town += 1
        restart = ((bool(ended.any()) and self.episodes_in_town >= self.config.episodes_per_town)
                   or self.steps_in_town >= self.config.town_steps)
        if restart:
            truncated |= ~ended  # the town goes: every episode in it ends here
            ended[:] = True
        finals: dict[str, Any] = {}
        for k in np.flatnonzero(ended):
            finals = self._add_info(finals, {"final_obs": observations[k], "final_info": infos[k]}, int(k))
        if restart:
            observations, infos = self._start_town()
        else:
            for k in np.flatnonzero(ended):
                started = time.perf_counter()
                snapshot = self.world.replace_ego(int(k))
                observations[k], infos[k] = self.egos[k].begin_episode(snapshot, self.town)
                self.timings["replace"] += time.perf_counter() - started
        return self._batch(observations), rewards, terminated, truncated, self._vector_info(infos, finals)

    def close_extras(self, **kwargs: Any) -> None:
        self.world.close()

    # --- the town ------------------------------------------------------------------------------

    def _start_town(self) -> tuple[list[dict[str, np.ndarray]], list[dict[str, Any]]]:
        """Start SUMO with a town and traffic drawn from the env's generator; each ego's first step."""
        started = time.perf_counter()
        town, snapshots = start_training(
            self.config, self._np_random, self._fixed_town or None,
            lambda name, seed, vehicles, pedestrians: self.world.reset_egos(name, seed, vehicles, pedestrians,
                                                                            [None] * self.num_envs))
        self.town, self.episodes_in_town, self.steps_in_town = town, 0, 0
        self.town_restarts += 1
        self.timings["restart"] += time.perf_counter() - started
        firsts = [ego.begin_episode(snapshot, town) for ego, snapshot in zip(self.egos, snapshots)]
        return [first[0] for first in firsts], [first[1] for first in firsts]

    def _batch(self, observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        self._observations = concatenate(self.single_observation_space, observations, self._observations)
        return copy.deepcopy(self._observations)

    def _vector_info(self, infos: list[dict[str, Any]], finals: dict[str, Any] | None = None) -> dict[str, Any]:
        vector = dict(finals or {})
        for k, info in enumerate(infos):
            vector = self._add_info(vector, info, k)
        return vector

