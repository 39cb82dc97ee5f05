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
``checkpoint_<n>.pt`` file directly inside its run's checkpoint folder (services/evaluator/schedule.py);
anything else is rejected and counted.

Route suites can be shared: helper evaluators (``role="helper"``) drive routes of the checkpoint this one
is scoring, claimed over zenoh, and send their records back (services/evaluator/sharing.py).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import socket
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
from common.env_id import DEFAULT_ENV_ID
from common.evaluation import evaluate, evaluate_suite, suite_entries, summarize_repetitions
from common.ppo.checkpoint import load_policy
from common.ppo.vector_env import EnvFactory
from common.results import ResultStore, score_of
from common.route_workers import DriverSpec, RoutePool
from common.stop import Interrupted
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult, WireError
from common.wire.session import WireConfig, open_session, put, query
from services.evaluator.envs import worker as env_worker
from services.evaluator.schedule import Pending, checkpoint_inside
from services.evaluator.sharing import ClaimDesk, RouteBook, drive_book, run_helper
from services.lifecycle import (
    AlivePeers,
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
    """This evaluator's name in the run; a helper left at the default takes helper-<host>-<pid>."""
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
    repetitions: int = 1
    """Route suites: drive each route this many times per checkpoint, each with other traffic seeds; the
    metrics are means over repetitions, ``<name>/std`` their spread. Each repetition costs a whole suite:
    raise ``eval_every`` (or add helpers) so scoring keeps up with the learner."""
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
    role: str = "lead"
    """"lead": schedules, scores and stores (one per run). "helper": drives routes of the lead's current
    checkpoint, claimed over zenoh, with its own env processes; it stores nothing (a route suite only)."""
    claim_timeout_s: float = 1800.0
    """A helper's claimed route not back after this long is driven again by whoever asks next [s]."""
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        if self.role not in ("lead", "helper"):
            raise ConfigError(f'role must be "lead" or "helper", got {self.role!r}')
        if self.role == "helper" and self.evaluator_id == "evaluator":  # helpers of a run need their own names
            host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname()) or "host"
            object.__setattr__(self, "evaluator_id", f"helper-{host}-{os.getpid()}")
        try:
            keys.check_name("evaluator_id", self.evaluator_id)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        if self.role == "helper" and (self.env.get("mode") != "eval" or not self.env.get("suite") or self.in_process):
            raise ConfigError('a helper drives route suites in env processes: set env.mode="eval", env.suite '
                              "and in_process=false")
        if self.claim_timeout_s <= 0:
            raise ConfigError(f"claim_timeout_s must be positive, got {self.claim_timeout_s}")
        for name in ("episodes", "num_envs", "step_budget", "torch_threads", "repetitions"):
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


def run_evaluator(config: EvaluatorConfig, stop: StopSignal) -> int:
    torch.set_num_threads(config.torch_threads)
    run = config.wire.run
    store = ResultStore(config.results_dir, config.step_budget)
    store_lock = threading.Lock()
    pending = Pending(config.checkpoint_folder)
    timer = PhaseTimer()
    # A PlanRL env in evaluation mode drives each route of its suite once; any other env runs episodes.
    entries = suite_entries(config.env) if config.env.get("mode") == "eval" else ()
    route_count = len(entries)
    suite = config.suite or str(config.env.get("suite", "")) or config.env_id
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
    desk: ClaimDesk | None = None

    def scoring_status() -> dict[str, float | int | str]:
        book = desk.book if desk is not None else None
        if book is not None and "acting" in scoring:  # helpers' routes count too
            scoring["routes_done"] = book.recorded(str(scoring["acting"]))
        return {"idle": 0, "evaluated": len(store), **scoring}

    def route_done(record: dict) -> None:
        scoring["routes_done"] = int(scoring.get("routes_done", 0)) + 1
        if stop.is_set():  # a parent gone (no signal to interrupt with): stop at the next route, not the suite's end
            raise Interrupted(stop.reason)

    def score(policy: Any, acting: str, book: RouteBook | None) -> tuple[dict[str, float], list[dict]]:
        scoring.update(acting=acting, routes_done=0)
        sample = acting == "sampled"
        if not route_count:
            return evaluate(policy, make_envs, suite, config.episodes, config.seed, sample)
        if book is None:
            return evaluate_suite(policy, config.env_id, config.env, config.num_envs, config.seed,
                                  in_process=True, sample=sample, on_record=route_done,
                                  repetitions=config.repetitions)
        records = drive_book(book, acting, DriverSpec.of(policy, sample), pool, entries, evaluators.names,
                             stop.wait, route_done)
        return summarize_repetitions(records), records

    def score_checkpoint(policy: Any, announcement: CheckpointAnnouncement) -> tuple[dict[str, float], list[dict]]:
        """Scores and records by the mode; with ``sampled``, the sampled scores as ``sampled/<name>`` too."""
        actings = ("mode", "sampled") if config.sampled else ("mode",)
        runs = route_count * config.repetitions
        book = (RouteBook(announcement, suite, actings, runs, config.seed, config.evaluator_id, config.claim_timeout_s)
                if pool is not None else None)
        if desk is not None:
            desk.book = book
        try:
            metrics, records = score(policy, "mode", book)
            for acting in actings[1:]:
                other, _ = score(policy, acting, book)
                metrics.update({f"{acting}/{name}": value for name, value in other.items()})
        finally:
            if desk is not None:
                desk.book = None
        if book is not None and len(book.driven_by) > 1:
            log.info("step %d: routes driven by %s", announcement.step,
                     ", ".join(f"{who} {count}" for who, count in sorted(book.driven_by.items())))
        return metrics, records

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
        heartbeats = Heartbeats(session, run, "evaluator", config.evaluator_id)
        if config.role == "helper":
            log.info("evaluator %s helps the lead of run %s with %d env processes", config.evaluator_id, run,
                     config.num_envs)
            try:
                with stop.interrupting():
                    run_helper(session, run, config.evaluator_id, suite, pool, entries, spaces,
                               lambda path: checkpoint_inside(path, config.checkpoint_folder), stop, heartbeats)
            except Interrupted:
                pass
            finally:
                token.undeclare()
                pool.close()
            log.info("evaluator %s stopped (%s)", config.evaluator_id, stop.reason or "done")
            return 0
        evaluators = AlivePeers(session, run, "evaluator")
        desk = ClaimDesk(session, run) if pool is not None else None
        subscriber = session.declare_subscriber(
            keys.checkpoint_announcements(run), lambda s: pending.offer(str(s.key_expr), s.payload.to_bytes())
        )
        queryable = session.declare_queryable(keys.results_query(run), answer, complete=True)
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
                    scoring.update(scoring_step=announcement.step, routes_total=route_count * config.repetitions)
                    # A suite takes minutes: a stop signal ends it at once instead of after planrl up's grace
                    # period, when SIGKILL would leave env processes to die on their own.
                    with timer.phase("evaluate"), heartbeats.in_background(scoring_status), stop.interrupting():
                        metrics, records = score_checkpoint(policy, announcement)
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
            for declared in (subscriber, queryable, token, evaluators, desk):
                if declared is not None:
                    declared.undeclare()
            if pool is not None:
                pool.close()
    log.info("evaluator stopped (%s) with %d results", stop.reason or "done", len(store))
    return 0


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl evaluator", __doc__, EvaluatorConfig, run_evaluator, argv)


if __name__ == "__main__":
    sys.exit(main())
