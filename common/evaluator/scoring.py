"""Scoring one checkpoint the way its env asks: episodes, a route suite in this process, or a route suite
driven by one pool of env processes from a ``RouteBook`` that helper evaluators share.

A PlanRL env in evaluation mode drives each route of its suite once; any other env runs episodes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from common.evaluation import evaluate, evaluate_suite, suite_entries, summarize_repetitions
from common.evaluator.book import RouteBook, drive_book
from common.evaluator.envs import Envs as EvaluatorEnvs
from common.evaluator.envs import worker as env_worker
from common.ppo.vector_env import EnvFactory
from common.route_workers import DriverSpec, RoutePool
from common.sim.metrics import RouteRecord, record_to_dict
from common.stop import Interrupted
from common.wire.schema import CheckpointAnnouncement

log = logging.getLogger("planrl.evaluator")

Status = dict[str, float | int | str]


class Scorer:
    """Scores policies of one evaluation env; holds its env pool for the whole run (no spawn and no town
    load per checkpoint; after a failure the pool starts new workers for the next one).

    ``stop`` is the process's stop signal (``is_set()``, ``wait(seconds)``, ``reason``): set, scoring ends
    at the next route instead of at the suite's end.
    """

    def __init__(self, env_id: str, env: Mapping[str, Any], stop: Any, *, suite: str = "", episodes: int = 10,
                 num_envs: int = 2, seed: int = 100_000, repetitions: int = 1, sampled: bool = False,
                 in_process: bool = False, lead: str = "evaluator", claim_timeout_s: float = 1800.0) -> None:
        self.env_id, self.env, self.stop = env_id, dict(env), stop
        self.episodes, self.num_envs, self.seed, self.repetitions = episodes, num_envs, seed, repetitions
        self.actings = ("mode", "sampled") if sampled else ("mode",)
        self.in_process, self.lead, self.claim_timeout_s = in_process, lead, claim_timeout_s
        self.entries: Sequence = suite_entries(self.env) if self.env.get("mode") == "eval" else ()
        self.route_count = len(self.entries)
        self.suite = suite or str(self.env.get("suite", "")) or env_id
        probe = EnvFactory(env_id, self.env)()
        self.spaces = probe.observation_space, probe.action_space
        probe.close()
        self.pool = (RoutePool(env_id, {**self.env, "mode": "eval"}, num_envs)
                     if self.route_count and not in_process else None)
        self.book: RouteBook | None = None
        """The book of the checkpoint being scored from the pool; None between checkpoints."""
        self.scoring: Status = {}
        """What is being scored, for heartbeats and planrl results: routes done of the suite, per checkpoint."""

    def status(self, evaluated: int) -> Status:
        book = self.book
        if book is not None and "acting" in self.scoring:  # helpers' routes count too
            self.scoring["routes_done"] = book.recorded(str(self.scoring["acting"]))
        return {"idle": 0, "evaluated": evaluated, **self.scoring}

    def score_checkpoint(self, policy: Any, announcement: CheckpointAnnouncement,
                         alive: Callable[[], Sequence[str]]) -> tuple[dict[str, float], list[dict]]:
        """Scores and records by the mode; with ``sampled``, the sampled scores as ``sampled/<name>`` too.
        The records are as an ``EvaluationResult`` carries them (route records made flat dicts here, once).
        ``alive()`` names the evaluators holding a liveliness token (claims of the others are taken back)."""
        self.scoring.clear()
        self.scoring.update(scoring_step=announcement.step, routes_total=self.route_count * self.repetitions)
        runs = self.route_count * self.repetitions
        book = (RouteBook(announcement, self.suite, self.actings, runs, self.seed, self.lead, self.claim_timeout_s)
                if self.pool is not None else None)
        self.book = book
        try:
            metrics, records = self._score(policy, "mode", book, alive)
            for acting in self.actings[1:]:
                other, _ = self._score(policy, acting, book, alive)
                metrics.update({f"{acting}/{name}": value for name, value in other.items()})
        finally:
            self.book = None
        if book is not None and len(book.driven_by) > 1:
            log.info("step %d: routes driven by %s", announcement.step,
                     ", ".join(f"{who} {count}" for who, count in sorted(book.driven_by.items())))
        return metrics, records

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()

    def _score(self, policy: Any, acting: str, book: RouteBook | None,
               alive: Callable[[], Sequence[str]]) -> tuple[dict[str, float], list[dict]]:
        self.scoring.update(acting=acting, routes_done=0)
        sample = acting == "sampled"
        if not self.route_count:
            return evaluate(policy, self._make_envs, self.suite, self.episodes, self.seed, sample)
        if book is None:
            summary, records = evaluate_suite(policy, self.env_id, self.env, self.num_envs, self.seed,
                                              in_process=True, sample=sample, on_record=self._route_done,
                                              repetitions=self.repetitions)
        else:
            records = drive_book(book, acting, DriverSpec.of(policy, sample), self.pool, self.entries, alive,
                                 self.stop.wait, self._route_done)
            summary = summarize_repetitions(records)
        return summary, [record_to_dict(record) for record in records]

    def _route_done(self, record: RouteRecord) -> None:
        self.scoring["routes_done"] = int(self.scoring.get("routes_done", 0)) + 1
        if self.stop.is_set():  # a parent gone (no signal to interrupt with): stop at the next route
            raise Interrupted(self.stop.reason)

    def _make_envs(self) -> gym.vector.VectorEnv:
        factories = [EnvFactory(self.env_id, self.env)] * self.num_envs
        if self.in_process:
            return gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED)
        return EvaluatorEnvs(factories, context="spawn", autoreset_mode=AutoresetMode.DISABLED, worker=env_worker)
