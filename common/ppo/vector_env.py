"""Vector envs for PPO rollouts: env processes, each stepping one env or a batch of envs.

Kept apart from the rollout code so that a spawned env process imports only gymnasium and the env, not
torch and the policy.

``make_vector_env(env_id, P)`` runs P copies of the env, each in its own spawned process (gymnasium's
AsyncVectorEnv). ``make_vector_env(env_id, P, egos_per_env=K)`` runs P processes that each step a vector
env of K envs, made by ``make_env_batch``: the env's own vector entry point where it has one (PlanRL/Town-v0:
K egos sharing one SUMO town, ``common.sim.multi_env``), else K copies in a SyncVectorEnv. The policy
sees one vector env of P·K slots (``ProcessVectorEnv``): slot p·K + k is env k of process p, always.
Every one of them resets finished envs in the same step (``AutoresetMode.SAME_STEP``).
"""

from __future__ import annotations

import copy
import dataclasses
import multiprocessing
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, create_shared_memory, read_from_shared_memory

from common.env_id import env_spec, gymnasium_id

DEFAULT_EGOS_PER_ENV = 8
"""Envs per env process for an env with a vector entry point (PlanRL/Town-v0: egos sharing one town):
``python -m benchmarks.bench_env --egos 1 4 8 16`` measured 2.3-3.0x, 2.8-3.2x and 2.8-3.7x the per-ego
steps/s of a town per ego for K = 4, 8, 16 in two runs (grid_two_lane, 80 vehicles, 80 walkers, random
actions, resets included); 8 gains most of it, and 2 processes x 8 egos x 128-step segments fill the
compact preset's 2048-sample update in one collect."""


@dataclasses.dataclass(frozen=True)
class EnvFactory:
    """A picklable ``gym.make(env_id, **kwargs)`` for env processes.

    ``env_id`` may be "module:Namespace/Name-vN" (gymnasium imports the module first); a bare "PlanRL/…"
    id is handed on with its registering module (``common.env_id.gymnasium_id``).
    """

    env_id: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __call__(self) -> gym.Env:
        return gym.make(gymnasium_id(self.env_id), **dict(self.kwargs))


def make_vector_env(
    env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None, asynchronous: bool = True,
    egos_per_env: int = 1,
) -> gym.vector.VectorEnv:
    """``num_envs`` env processes (in this process when not ``asynchronous``), each with ``egos_per_env``
    envs: ``num_envs × egos_per_env`` slots in all (see the module docstring)."""
    if num_envs < 1 or egos_per_env < 1:
        raise ValueError(f"num_envs and egos_per_env must be at least 1, got {num_envs} and {egos_per_env}")
    env_spec(env_id)  # here first, so a missing env is one clear error rather than one per process
    kwargs = dict(env_kwargs or {})
    if egos_per_env > 1:
        if not asynchronous:  # one process: one batch of every slot (PlanRL: one town with all the egos)
            return make_env_batch(env_id, num_envs * egos_per_env, kwargs)
        return ProcessVectorEnv(env_id, num_envs, egos_per_env, kwargs)
    factories = [EnvFactory(env_id, kwargs)] * num_envs
    if asynchronous:
        return gym.vector.AsyncVectorEnv(factories, context="spawn", autoreset_mode=AutoresetMode.SAME_STEP)
    return gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.SAME_STEP)


def egos_per_env(env_id: str, wanted: int = 0) -> int:
    """``wanted`` envs per env process, or when 0, ``DEFAULT_EGOS_PER_ENV`` for an env with a vector entry
    point and 1 (a process each) for any other: copies of such an env gain nothing by sharing a process."""
    if wanted:
        return wanted
    return DEFAULT_EGOS_PER_ENV if env_spec(env_id).vector_entry_point is not None else 1


def make_env_batch(env_id: str, count: int, env_kwargs: Mapping[str, Any] | None = None) -> gym.vector.VectorEnv:
    """``count`` envs stepped in this process, same-step autoreset: through the env's vector entry point
    when it has one (``gymnasium.make_vec``), else as a SyncVectorEnv of copies."""
    kwargs = dict(env_kwargs or {})
    if env_spec(env_id).vector_entry_point is not None:
        return gym.make_vec(gymnasium_id(env_id), num_envs=count, vectorization_mode="vector_entry_point", **kwargs)
    return gym.vector.SyncVectorEnv([EnvFactory(env_id, kwargs)] * count, autoreset_mode=AutoresetMode.SAME_STEP)


class ProcessVectorEnv(gym.vector.VectorEnv):
    """``processes`` spawned processes, each stepping ``make_env_batch(env_id, envs_per_process)``, as one
    vector env of ``processes × envs_per_process`` slots. Observations come back through shared memory,
    the rest through pipes; a failure in an env process raises RuntimeError naming it."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, env_id: str, processes: int, envs_per_process: int,
                 env_kwargs: Mapping[str, Any] | None = None) -> None:
        kwargs = dict(env_kwargs or {})
        probe = EnvFactory(env_id, kwargs)()  # the spaces, as AsyncVectorEnv finds them
        self.single_observation_space, self.single_action_space = probe.observation_space, probe.action_space
        probe.close()
        self.num_envs = processes * envs_per_process
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._width = envs_per_process
        context = multiprocessing.get_context("spawn")
        memory = create_shared_memory(self.single_observation_space, self.num_envs, ctx=context)
        self._memory = memory  # held: the children attach to it by name after this returns
        self._observations = read_from_shared_memory(self.single_observation_space, memory, self.num_envs)
        self._pipes, self._processes = [], []
        self._unsent: set[int] = set()
        """Processes whose pipe broke on the last send: their answer is an error, not a read."""
        for index in range(processes):
            parent, child = context.Pipe()
            process = context.Process(
                target=_serve, name=f"env-batch-{index}", daemon=True,
                args=(env_id, kwargs, envs_per_process, index * envs_per_process, self.num_envs,
                      self.single_observation_space, memory, child))
            process.start()
            child.close()
            self._pipes.append(parent)
            self._processes.append(process)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        infos = self._exchange([("reset", None if seed is None else seed + index, options)
                                for index in range(len(self._pipes))])
        return copy.deepcopy(self._observations), concat_infos(infos, self._width)

    def step(self, actions):
        actions = np.asarray(actions)
        results = self._exchange([("step", actions[rows]) for rows in self.parts])
        rewards, terminated, truncated = (np.concatenate([result[k] for result in results]) for k in range(3))
        infos = concat_infos([result[3] for result in results], self._width)
        return copy.deepcopy(self._observations), rewards, terminated, truncated, infos

    @property
    def parts(self) -> list[slice]:
        """The slots of each env process: ``send_actions(p, …)`` steps those of process p alone."""
        return [slice(index * self._width, (index + 1) * self._width) for index in range(len(self._pipes))]

    def send_actions(self, index: int, actions: np.ndarray) -> None:
        """Start a step of env process ``index``'s envs; ``receive_step(index)`` waits for it. A collector
        acts for one process while the others step, so the policy and the envs work at the same time."""
        self._send(index, ("step", np.asarray(actions)))

    def receive_step(self, index: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """(observations, rewards, terminated, truncated, infos) of process ``index``'s step, for its slots
        only. The observations are views of the shared memory, valid until that process steps again."""
        [(rewards, terminated, truncated, infos)] = _checked([self._answer(index)])
        observations = observation_rows(self._observations, self.parts[index])
        return observations, rewards, terminated, truncated, infos

    def close_extras(self, timeout: float | None = None, terminate: bool = False, **kwargs: Any) -> None:
        for pipe, process in zip(self._pipes, self._processes):
            if terminate or not process.is_alive():
                process.terminate()
                continue
            try:
                pipe.send(("close",))
                if pipe.poll(timeout if timeout is not None else 30.0):
                    pipe.recv()
            except (BrokenPipeError, EOFError, ConnectionResetError):
                pass  # it is gone already
        for pipe, process in zip(self._pipes, self._processes):
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
            pipe.close()

    def _exchange(self, messages: list[tuple]) -> list[Any]:
        """Send each process its message, then take every answer (all of them, so none is left unread)."""
        for index, message in enumerate(messages):
            self._send(index, message)
        return _checked([self._answer(index) for index in range(len(self._pipes))])

    def _send(self, index: int, message: tuple) -> None:
        try:
            self._pipes[index].send(message)
        except (BrokenPipeError, ConnectionResetError):
            self._unsent.add(index)

    def _answer(self, index: int) -> tuple[str, Any]:
        """("ok", value) or ("error", why) from process ``index`` for the message sent to it last."""
        try:
            if index in self._unsent:
                raise EOFError
            return self._pipes[index].recv()
        except (EOFError, ConnectionResetError):
            self._unsent.discard(index)
            self._processes[index].join(timeout=1.0)
            return "error", f"env process {index} died (exit code {self._processes[index].exitcode})"


def _checked(answers: list[tuple[str, Any]]) -> list[Any]:
    failed = [value for status, value in answers if status == "error"]
    if failed:
        raise RuntimeError(f"an env process failed: {failed[0]}")
    return [value for _, value in answers]


def observation_rows(observations: Any, rows: slice) -> Any:
    """The given rows of a batch of observations (a Dict space's too), as views."""
    if isinstance(observations, Mapping):
        return {key: observation_rows(value, rows) for key, value in observations.items()}
    return observations[rows]


def _serve(env_id: str, kwargs: dict[str, Any], count: int, offset: int, total: int, space: gym.Space,
           memory: Any, pipe: Any) -> None:
    """An env process: step a batch of ``count`` envs, its observations at rows offset.. of shared memory."""
    envs = None
    try:
        envs = make_env_batch(env_id, count, kwargs)
        rows = read_from_shared_memory(space, memory, total)
        while True:
            command, *values = pipe.recv()
            if command == "close":
                pipe.send(("ok", None))
                return
            if command == "reset":
                observations, infos = envs.reset(seed=values[0], options=values[1])
                answer: Any = infos
            else:
                observations, rewards, terminated, truncated, infos = envs.step(values[0])
                answer = (rewards, terminated, truncated, infos)
            _write(rows, observations, offset, count)
            pipe.send(("ok", answer))
    except (KeyboardInterrupt, EOFError, ConnectionError):
        pass  # the parent stopped, or is stopping, or died (a reset connection, not only an EOF)
    except Exception as error:  # noqa: BLE001 - reported to the parent, which decides
        pipe.send(("error", f"{type(error).__name__}: {error}"))
    finally:
        if envs is not None:
            envs.close()


def _write(rows: Any, observations: Any, offset: int, count: int) -> None:
    if isinstance(rows, Mapping):
        for key, part in rows.items():
            _write(part, observations[key], offset, count)
    else:
        rows[offset:offset + count] = observations


def concat_infos(parts: list[dict[str, Any]], width: int) -> dict[str, Any]:
    """One vector info of ``len(parts) × width`` envs from the vector infos of batches of ``width`` envs
    (gymnasium's layout: each key an array over envs, ``_key`` its mask; nested dicts likewise)."""
    merged: dict[str, Any] = {}
    keys = list(dict.fromkeys(key for part in parts for key in part if not key.startswith("_")))
    for key in keys:
        present = [part.get(key) for part in parts]
        sample = next(value for value in present if value is not None)
        if isinstance(sample, dict):
            merged[key] = concat_infos([value or {} for value in present], width)
        else:
            merged[key] = np.concatenate([value if value is not None else _blank(sample, width) for value in present])
        merged[f"_{key}"] = np.concatenate([part.get(f"_{key}", np.zeros(width, bool)) for part in parts])
    return merged


def _blank(sample: np.ndarray, width: int) -> np.ndarray:
    if sample.dtype == object:
        return np.full(width, None, dtype=object)
    return np.zeros((width, *sample.shape[1:]), sample.dtype)
