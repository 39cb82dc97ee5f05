"""Driving suite routes in worker processes that each own one env and one driver.

The driver runs inside the env's process: the scripted driver needs the env's privileged state (world
snapshot and route), which never leaves that process, and a policy acting there costs no per-step
transfer of observations. A worker takes a route index (and a repetition: the same route with another
traffic seed), drives that route to its end and sends back one record; whichever worker is free takes the
next route, so slow routes do not hold up the rest.

A route that cannot be planned, or whose simulation fails (RouteError, WorldError, TownError), becomes a
failed record (completion 0, driving score 0, ``failure`` the reason) and the suite goes on; so does a
worker that dies (a crashed simulator), which is replaced. Any other exception is a bug and is raised in
the caller with the worker's traceback. A ``RoutePool`` keeps its workers, their envs and loaded towns,
from one suite to the next; a new driver is sent to a worker only when it changes.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from multiprocessing.connection import Connection, wait
from typing import TYPE_CHECKING, Any

import numpy as np

from common.child_process import die_with_parent

if TYPE_CHECKING:
    from common.sim.metrics import RouteRecord

SCRIPTED = "scripted"


@dataclasses.dataclass(frozen=True)
class DriverSpec:
    """Who drives, in a form that crosses process boundaries: the scripted driver or a policy's weights."""

    kind: str = SCRIPTED
    """"scripted" or "policy"."""
    policy: bytes = b""
    """kind "policy": its policy bytes (``common.wire.tensors.policy_to_bytes``)."""
    sample: bool = False
    """kind "policy": act by sampling the action distribution (seeded per route), not its mode."""

    @staticmethod
    def of(driver: Any, sample: bool = False) -> DriverSpec:
        """A spec from "scripted", a DriverSpec or a ``common.policy.Policy``."""
        if isinstance(driver, DriverSpec):
            return dataclasses.replace(driver, sample=sample) if sample else driver
        if driver == SCRIPTED:
            return DriverSpec()
        from common.wire.tensors import policy_to_bytes

        return DriverSpec("policy", policy_to_bytes(driver.state_dict(), driver.config), sample)


def make_env(env_id: str, env_kwargs: Mapping[str, Any]) -> Any:
    """The env a worker drives; without gymnasium's passive checker, which loses its place when a reset
    raises (an unplannable route) and then fails the next route's first step."""
    import gymnasium as gym

    from common.env_id import gymnasium_id

    return gym.make(gymnasium_id(env_id), disable_env_checker=True, **dict(env_kwargs))


Actor = tuple[Callable[[dict[str, np.ndarray]], np.ndarray], Callable[[int], None]]
"""(observation -> action, start of a route with its seed)."""


def _make_actor(spec: DriverSpec, env: Any) -> Actor:
    """The driver of ``env`` (a gymnasium env around PlanRLEnv)."""
    plan_env = env.unwrapped
    if spec.kind == SCRIPTED:
        from common.sim.scripted import ScriptedDriver

        driver = ScriptedDriver(geometry=plan_env.ego_geometry)
        mode = plan_env.config.action_mode
        return (lambda _: driver.act(plan_env.snapshot, plan_env.route, mode)), (lambda _: None)
    import torch

    from common.config import from_dict
    from common.policy import Policy, PolicyConfig
    from common.wire.tensors import policy_from_bytes, state_dict_from_weights

    torch.set_num_threads(1)  # one core per worker; the workers run side by side
    weights = policy_from_bytes(spec.policy)
    policy = Policy.build(from_dict(PolicyConfig, weights.policy), env.observation_space, env.action_space)
    policy.load_state_dict(state_dict_from_weights(weights))
    policy.eval()

    return (lambda observation: policy.act_one(observation, deterministic=not spec.sample)), torch.manual_seed  # sampled actions repeat for a route's seed, whichever worker drives it


RouteRun = int | tuple[int, int]
"""A route index (its first drive), or (route index, repetition)."""


def run_of(item: RouteRun) -> tuple[int, int]:
    """(route index, repetition) of a ``RouteRun``."""
    return (int(item), 0) if isinstance(item, (int, np.integer)) else (int(item[0]), int(item[1]))


def run_seed(seed: int, index: int, repetition: int) -> int:
    """The reset seed of route ``index`` in ``repetition`` of a suite driven with ``seed``: seed + index the
    first time, as before repetitions existed."""
    from common.sim.suites import repetition_seed

    return repetition_seed(seed + index, repetition)


def failed_record(index: int, reason: str, repetition: int = 0) -> RouteRecord:
    """The record of a route that could not be driven: it scores zero (the caller fills in id and town)."""
    from common.sim.metrics import RouteRecorder

    return dataclasses.replace(RouteRecorder("", "", 0.0, index, repetition).record(), ended_by="failed",
                               failure=reason)


def drive_route(env: Any, actor: Actor, index: int, seed: int, repetition: int = 0) -> RouteRecord:
    """Drive route ``index`` of the env's suite to its end (with the traffic of ``repetition``); its
    leaderboard record, return and length included."""
    act, start = actor
    start(seed)
    from common.sim.routes import RouteError
    from common.sim.sumo.towns import TownError
    from common.sim.sumo.world import WorldError

    try:
        observation, _ = env.reset(seed=seed, options={"route_index": index, "repetition": repetition})
        while True:
            observation, _, terminated, truncated, info = env.step(act(observation))
            if terminated or truncated:
                return info["route_record"]
    except (RouteError, WorldError, TownError) as error:
        return failed_record(index, f"{type(error).__name__}: {error}", repetition)


def _worker(connection: Connection, env_id: str, env_kwargs: Mapping[str, Any]) -> None:
    """Messages: ("driver", DriverSpec) sets who drives; ("route", (index, seed, repetition)) drives one;
    None ends."""
    die_with_parent()
    env = None
    try:
        env = make_env(env_id, env_kwargs)
        actor = None
        while (message := connection.recv()) is not None:
            kind, payload = message
            if kind == "driver":
                actor = _make_actor(payload, env)
            else:
                index, seed, repetition = payload
                connection.send(("record", drive_route(env, actor, index, seed, repetition)))
    except EOFError:
        pass  # the caller went away
    except BaseException:  # noqa: BLE001 - reported to the caller, who raises it
        connection.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()


class _Worker:
    def __init__(self, context: Any, target_args: tuple) -> None:
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_worker, args=(child, *target_args), daemon=True)
        self.process.start()
        child.close()
        self.job: tuple[int, int, int] | None = None
        self.driver: DriverSpec | None = None

    def drive(self, spec: DriverSpec, job: tuple[int, int, int]) -> None:
        if self.driver != spec:
            self.connection.send(("driver", spec))
            self.driver = spec
        self.job = job
        self.connection.send(("route", job))

    def stop(self) -> None:
        if self.job is not None:  # interrupted mid-route (the caller failed or was stopped): no need to wait
            self.process.terminate()
        try:
            self.connection.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=30)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.connection.close()


class RoutePool:
    """Env worker processes that outlive one suite: each keeps its env, and the towns it has loaded, from
    one ``drive`` to the next, so an evaluator scoring checkpoint after checkpoint spawns and loads once.

        with RoutePool("PlanRL/Town-v0", {"mode": "eval", "suite": "procedural_eval"}, 2) as pool:
            records = list(pool.drive(DriverSpec.of(policy), range(24), seed=0))
    """

    def __init__(self, env_id: str, env_kwargs: Mapping[str, Any], num_workers: int) -> None:
        if num_workers < 1:
            raise ValueError(f"num_workers must be at least 1, got {num_workers}")
        self._context = multiprocessing.get_context("spawn")
        self._target_args = (env_id, dict(env_kwargs))
        self._size = num_workers
        self._workers = self._start()

    @property
    def size(self) -> int:
        return self._size

    def _start(self) -> list[_Worker]:
        return [_Worker(self._context, self._target_args) for _ in range(self._size)]

    def drive(self, spec: DriverSpec, routes: Iterable[RouteRun], seed: int) -> Iterator[RouteRecord]:
        """Records of ``routes`` (indices, or (index, repetition) pairs) as they finish (in any order); route
        r is reset with seed ``run_seed(seed, r, repetition)``, ``seed + r`` the first time.
        ``routes`` is read lazily, one route whenever a worker is free, so it may be a claim on shared
        work. A worker that dies fails its route and is replaced; an error (or a stop) closes the pool,
        and the next call starts new workers."""
        if not self._workers:
            self._workers = self._start()
        jobs = ((index, run_seed(seed, index, repetition), repetition)
                for index, repetition in map(run_of, routes))
        workers = self._workers
        try:
            for worker in workers:
                job = next(jobs, None)
                if job is None:
                    break
                worker.drive(spec, job)
            while any(worker.job is not None for worker in workers):
                busy = {worker.connection: worker for worker in workers if worker.job is not None}
                for connection in wait(list(busy)):
                    worker = busy[connection]
                    try:
                        kind, payload = connection.recv()
                    except (EOFError, OSError):
                        worker.process.join(timeout=5)
                        index, _, repetition = worker.job
                        yield failed_record(index, f"the env process died (exit code {worker.process.exitcode})",
                                            repetition)
                        workers[workers.index(worker)] = worker = _Worker(self._context, self._target_args)
                    else:
                        if kind == "error":
                            raise RuntimeError(f"an evaluation worker failed:\n{payload}")
                        yield payload
                    worker.job = None
                    job = next(jobs, None)
                    if job is not None:
                        worker.drive(spec, job)
        except BaseException:
            self.close()  # a worker mid-route cannot take the next suite
            raise

    def close(self) -> None:
        for worker in self._workers:
            worker.stop()
        self._workers = []

    def __enter__(self) -> RoutePool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def drive_routes(spec: DriverSpec, env_id: str, env_kwargs: Mapping[str, Any], routes: Sequence[RouteRun],
                 num_workers: int, seed: int) -> Iterator[RouteRecord]:
    """Records of ``routes`` as they finish (in any order), driven by ``num_workers`` new processes (seeds
    as ``RoutePool.drive``)."""
    if not routes:
        return
    with RoutePool(env_id, env_kwargs, min(num_workers, len(routes))) as pool:
        yield from pool.drive(spec, routes, seed)


def drive_routes_here(spec: DriverSpec, env_id: str, env_kwargs: Mapping[str, Any], routes: Sequence[RouteRun],
                      seed: int) -> Iterator[RouteRecord]:
    """``drive_routes`` in this process, one route after another (debugging, fast tests)."""
    env = make_env(env_id, env_kwargs)
    try:
        actor = _make_actor(spec, env)
        for index, repetition in map(run_of, routes):
            yield drive_route(env, actor, index, run_seed(seed, index, repetition), repetition)
    finally:
        env.close()
