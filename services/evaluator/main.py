"""``planrl evaluator``: scores announced checkpoints on a schedule, stores the results, answers queries.

    planrl evaluator --connect tcp/127.0.0.1:7447 --set results_dir=runs/try1/evaluation --set episodes=20

It learns about checkpoints from the learner's announcements (``planrl/<run>/checkpoint/<step>``) and,
at start and every ``rescan_seconds``, from the learner's ``checkpoints`` queryable, so nothing written
while it was down is missed. Checkpoints not yet in the results file are scored (common/evaluation.py) on a
schedule, not in order: the newest first whenever it is ``eval_every`` env steps past the newest scored
one, then the widest gaps; each result is appended durably, and a restart re-evaluates nothing. The best checkpoint within
``step_budget`` env steps is written to ``<results_dir>/best.pt``. Queries on ``planrl/<run>/results``:
no parameters: every result; ``?step=<n>``: that checkpoint's; ``?best``: the best one, naming best.pt
(the learner prunes its own file a few versions later).

An announcement is a claim from the network, which may be shared: the evaluator opens only a
``checkpoint_<n>.pt`` file directly inside its run's checkpoint folder, after resolving the path (so a
symlink out of the folder is refused too); anything else is rejected and counted.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
import zenoh
from gymnasium.vector import AutoresetMode

from common.config import ConfigError
from common.evaluation import evaluate, evaluate_suite
from common.ppo.checkpoint import CHECKPOINT_NAME, load_policy
from common.ppo.vector_env import EnvFactory
from common.results import ResultStore, score_of
from common.route_workers import RoutePool
from common.stop import Interrupted
from common.wire import keys
from common.wire.codec import Rejections, decode, encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult, WireError
from common.wire.session import WireConfig, open_session, put, query
from services.evaluator.envs import worker as env_worker
from services.lifecycle import (
    DEFAULT_ENV_ID,
    Heartbeats,
    PhaseTimer,
    StopSignal,
    check_folder,
    service_main,
)

log = logging.getLogger("planrl.evaluator")


@dataclasses.dataclass(frozen=True)
class EvaluatorConfig:
    """The evaluator process (DESIGN.md §5)."""

    evaluator_id: str = "evaluator"
    env_id: str = DEFAULT_ENV_ID
    """gymnasium id of the evaluation env."""
    env: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Keyword arguments for the evaluation env (evaluation mode, route suite entry, ...)."""
    suite: str = ""
    """Name recorded with the results; empty: the env id."""
    episodes: int = 10
    """Episodes per checkpoint; with a route suite (env mode "eval"), every route of the suite instead."""
    num_envs: int = 2
    """Evaluation envs stepping in parallel."""
    eval_every: int = 0
    """Env steps between scored checkpoints. Behind the learner, the evaluator scores the newest checkpoint
    first, then fills the widest gaps; one closer than this to a scored checkpoint is skipped. 0: every
    checkpoint, newest first."""
    sampled: bool = False
    """Also score each checkpoint by sampled actions (metrics ``sampled/<name>``), beside the mode's
    score that "best" is judged by: early in training the mode can stand still where samples drive."""
    seed: int = 100_000
    """Episode k of every checkpoint is seeded seed + k (apart from the training seeds)."""
    in_process: bool = False
    """Step the envs in this process (debugging, fast tests)."""
    results_dir: str = "runs/default/evaluation"
    """results.jsonl and best.pt go here."""
    checkpoint_dir: str = ""
    """The learner's checkpoint folder, the only one checkpoints are read from; empty: the folder
    ``checkpoints`` beside results_dir (<run_dir>/checkpoints, as the learner writes it)."""
    step_budget: int = 10_000_000
    """Only checkpoints within this many env steps compete for best (paper: 10M)."""
    rescan_seconds: float = 10.0
    """How often to ask the learner for the checkpoints it keeps [s]."""
    torch_threads: int = 1
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        for name in ("episodes", "num_envs", "step_budget", "torch_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.eval_every < 0:
            raise ConfigError(f"eval_every must be 0 or more env steps, got {self.eval_every}")
        if self.rescan_seconds <= 0:
            raise ConfigError(f"rescan_seconds must be positive, got {self.rescan_seconds}")
        check_folder("results_dir", self.results_dir)

    @property
    def checkpoint_folder(self) -> Path:
        return Path(self.checkpoint_dir) if self.checkpoint_dir else Path(self.results_dir).parent / "checkpoints"


def checkpoint_inside(announced: str, folder: Path) -> Path:
    """The announced checkpoint file if it lies directly inside ``folder`` once resolved; WireError otherwise."""
    path = Path(announced).resolve()
    if path.parent != folder.resolve() or not CHECKPOINT_NAME.match(path.name):
        raise WireError(f"checkpoint path {announced!r} is not a checkpoint file inside {folder}")
    return path


class Pending:
    """Announced checkpoints not yet evaluated (from broadcasts and from queries), each inside ``folder``,
    handed out by the evaluation schedule (``next``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._by_step: dict[int, CheckpointAnnouncement] = {}
        self._lock = threading.Lock()
        self.rejections = Rejections()

    def offer(self, source: str, payload: bytes) -> None:
        try:
            announcement = decode(payload, CheckpointAnnouncement)
            checkpoint_inside(announcement.path, self.folder)
        except WireError as error:
            self.rejections.record(source, error)
            return
        with self._lock:
            self._by_step.setdefault(announcement.step, announcement)

    def next(self, done: ResultStore, every: int) -> CheckpointAnnouncement | None:
        """The checkpoint to score next, or None when none is due.

        The newest, when it lies at least ``every`` env steps past the newest scored one (the evaluator
        starts, or has fallen behind the learner); otherwise the one farthest from every scored checkpoint,
        if that is at least ``every`` (filling the gaps left while behind). Checkpoints closer than
        ``every`` to a scored one are never due and are dropped. ``every`` 0: all, newest first.
        """
        least = max(every, 1)
        with self._lock:
            for step in [step for step in self._by_step if step in done]:
                del self._by_step[step]
            if not self._by_step:
                return None
            scored = sorted(result.step for result in done.all())
            newest = max(self._by_step)
            if not scored or newest - scored[-1] >= least:
                return self._by_step.pop(newest)

            def distance(step: int) -> int:
                k = bisect.bisect_left(scored, step)
                return min(abs(step - scored[j]) for j in (k - 1, k) if 0 <= j < len(scored))

            for step in [step for step in self._by_step if distance(step) < least]:
                del self._by_step[step]
            if not self._by_step:
                return None
            return self._by_step.pop(max(self._by_step, key=lambda step: (distance(step), step)))


def run_evaluator(config: EvaluatorConfig, stop: StopSignal) -> int:
    torch.set_num_threads(config.torch_threads)
    run = config.wire.run
    store = ResultStore(config.results_dir, config.step_budget)
    store_lock = threading.Lock()
    pending = Pending(config.checkpoint_folder)
    timer = PhaseTimer()
    # A PlanRL env in evaluation mode drives each route of its suite once; any other env runs episodes.
    route_count = 0
    suite = config.suite or str(config.env.get("suite", "")) or config.env_id
    if config.env.get("mode") == "eval":
        from common.sim.suites import load_suite

        carla_dir = config.env.get("carla_dir")
        route_count = len(load_suite(str(config.env["suite"]), Path(carla_dir) if carla_dir else None).entries)
    probe = EnvFactory(config.env_id, config.env)()
    spaces = probe.observation_space, probe.action_space
    probe.close()

    def make_envs() -> gym.vector.VectorEnv:
        factories = [EnvFactory(config.env_id, config.env)] * config.num_envs
        if config.in_process:
            return gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED)
        return gym.vector.AsyncVectorEnv(factories, context="spawn", autoreset_mode=AutoresetMode.DISABLED,
                                         worker=env_worker)

    # Route suites are driven by one pool of env processes for the whole run: no spawn and no town load
    # per checkpoint (after a failure the pool starts new workers for the next one).
    pool = (RoutePool(config.env_id, {**config.env, "mode": "eval"}, config.num_envs)
            if route_count and not config.in_process else None)

    # What is being scored, for heartbeats and planrl results: routes done of the suite, per checkpoint.
    scoring: dict[str, float | int | str] = {}

    def route_done(record: dict) -> None:
        scoring["routes_done"] = int(scoring.get("routes_done", 0)) + 1
        if stop.is_set():  # a parent gone (no signal to interrupt with): stop at the next route, not the suite's end
            raise Interrupted(stop.reason)

    def score(policy: Any, sample: bool) -> tuple[dict[str, float], list[dict]]:
        scoring.update(acting="sampled" if sample else "mode", routes_done=0)
        if not route_count:
            return evaluate(policy, make_envs, suite, config.episodes, config.seed, sample)
        if config.in_process:
            return evaluate_suite(policy, config.env_id, config.env, config.num_envs, config.seed,
                                  in_process=True, sample=sample, on_record=route_done)
        return evaluate_suite(policy, config.env_id, config.env, config.num_envs, config.seed,
                              sample=sample, pool=pool, on_record=route_done)

    def answer(query: zenoh.Query) -> None:
        parameters = query.parameters
        with store_lock:
            if parameters.get("best") is not None:
                best = store.best()
                if best is not None and store.best_path.is_file():
                    best = dataclasses.replace(best, checkpoint=str(store.best_path.absolute()))
                selected = [best] if best is not None else []
            elif parameters.get("step") is not None:
                try:
                    found = store.get(int(parameters.get("step")))
                except ValueError:
                    query.reply_err(f"step must be an integer, got {parameters.get('step')!r}".encode())
                    return
                selected = [found] if found is not None else []
            else:
                selected = store.all()
        for result in selected:
            query.reply(query.key_expr, encode(result))

    def rescan(session: zenoh.Session) -> None:
        for payload in query(session, keys.checkpoints_query(run), timeout=5.0)[0]:
            pending.offer("checkpoints query", payload)

    with open_session(config.wire) as session:
        token = session.liveliness().declare_token(keys.alive(run, "evaluator", config.evaluator_id))
        subscriber = session.declare_subscriber(
            keys.checkpoint_announcements(run), lambda s: pending.offer(str(s.key_expr), s.payload.to_bytes())
        )
        queryable = session.declare_queryable(keys.results_query(run), answer, complete=True)
        heartbeats = Heartbeats(session, run, "evaluator", config.evaluator_id)
        log.info("evaluator up: %d results on file in %s", len(store), store.path)
        last_scan = 0.0
        failures = 0
        try:
            while not stop.is_set():
                if time.monotonic() - last_scan > config.rescan_seconds:
                    with timer.phase("rescan"):
                        rescan(session)
                    last_scan = time.monotonic()
                announcement = pending.next(store, config.eval_every)
                if announcement is None:
                    best = store.best()
                    heartbeats.beat({"idle": 1, "evaluated": len(store), "failures": failures,
                                     "rejected": pending.rejections.total, "best_step": best.step if best else -1,
                                     "best_score": score_of(best) if best else 0.0, **timer.mean_ms()})
                    stop.wait(0.2)
                    continue
                try:  # checked again: a symlink may have appeared since the announcement
                    path = checkpoint_inside(announcement.path, config.checkpoint_folder)
                except WireError as error:
                    pending.rejections.record(f"checkpoint of step {announcement.step}", error)
                    continue
                if not path.is_file():
                    log.warning("checkpoint %s of step %d is gone (pruned?); skipped", announcement.path, announcement.step)
                    continue
                try:
                    with timer.phase("load"):
                        checkpoint = path.read_bytes()
                        policy = load_policy(checkpoint, *spaces)
                    scoring.clear()
                    scoring.update(scoring_step=announcement.step, routes_total=route_count)
                    beats = heartbeats.in_background(lambda: {"idle": 0, "evaluated": len(store), **scoring})
                    # A suite takes minutes: a stop signal ends it at once instead of after planrl up's grace
                    # period, when SIGKILL would leave env processes to die on their own.
                    with timer.phase("evaluate"), beats, stop.interrupting():
                        metrics, records = score(policy, sample=False)
                        if config.sampled:
                            sampled, _ = score(policy, sample=True)
                            metrics.update({f"sampled/{name}": value for name, value in sampled.items()})
                except Exception as error:  # noqa: BLE001 - a broken file or a crashed env must not stop us
                    failures += 1
                    log.warning("checkpoint of step %d not evaluated (%s: %s)", announcement.step,
                                type(error).__name__, error)
                    continue
                result = EvaluationResult(announcement.step, announcement.version, announcement.path, suite,
                                          metrics, tuple(records), time.time())
                try:
                    with timer.phase("store"), store_lock:
                        became_best = store.add(result, checkpoint)
                except OSError as error:  # a full or read-only disk: the next rescan offers it again
                    failures += 1
                    log.error("result of step %d not stored in %s: %s", result.step, store.directory,
                              error.strerror or error)
                    continue
                put(session, keys.evaluation(run, result.step), encode(result), "announcement")
                heartbeats.beat({"idle": 0, "evaluated": len(store), "last_step": result.step, "last_score": score_of(result)},
                                force=True)
                log.info("step %d (version %d): score %.3f%s", result.step, result.version, score_of(result),
                         "  best so far" if became_best else "")
        except Interrupted:
            log.info("scoring of step %s stopped part-way (%s); it is scored again on restart",
                     scoring.get("scoring_step", "?"), stop.reason)
        finally:
            for declared in (subscriber, queryable, token):
                declared.undeclare()
            if pool is not None:
                pool.close()
    log.info("evaluator stopped (%s) with %d results", stop.reason or "done", len(store))
    return 0


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl evaluator", __doc__, EvaluatorConfig, run_evaluator, argv)


if __name__ == "__main__":
    sys.exit(main())
