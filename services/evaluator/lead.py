"""The lead evaluator's process loop: take the next due checkpoint, score it, store and announce the result,
answer results queries. The schedule, the scoring and the store are common/'s (common/evaluator/)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import zenoh

from common.evaluator.schedule import Pending, checkpoint_inside
from common.evaluator.scoring import Scorer
from common.ppo.checkpoint import load_policy
from common.results import ResultStore, score_of
from common.stop import Interrupted
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult, WireError
from common.wire.session import put, query
from services.evaluator.sharing import ClaimDesk
from services.lifecycle import AlivePeers, Heartbeats, PhaseTimer, StopSignal

if TYPE_CHECKING:  # main imports this module
    from services.evaluator.main import EvaluatorConfig

log = logging.getLogger("planrl.evaluator")


class Lead:
    """One run's lead evaluator on an open session."""

    def __init__(self, config: EvaluatorConfig, session: zenoh.Session, scorer: Scorer, store: ResultStore,
                 stop: StopSignal, heartbeats: Heartbeats) -> None:
        self.config, self.session, self.scorer, self.store = config, session, scorer, store
        self.stop, self.heartbeats = stop, heartbeats
        self.run = config.wire.run
        self.store_lock = threading.Lock()
        self.pending = Pending(config.checkpoint_folder)
        self.timer = PhaseTimer()
        self.failures = 0

    def loop(self) -> None:
        """Score due checkpoints until stopped; declares its subscriber and queryables for as long."""
        run, session = self.run, self.session
        evaluators = AlivePeers(session, run, "evaluator")
        desk = ClaimDesk(session, run, lambda: self.scorer.book) if self.scorer.pool is not None else None
        subscriber = session.declare_subscriber(
            keys.checkpoint_announcements(run), lambda s: self.pending.offer(str(s.key_expr), s.payload.to_bytes())
        )
        queryable = session.declare_queryable(keys.results_query(run), self._answer, complete=True)
        log.info("evaluator up: %d results on file in %s", len(self.store), self.store.path)
        last_scan = 0.0
        try:
            while not self.stop.is_set():
                if time.monotonic() - last_scan > self.config.rescan_seconds:
                    with self.timer.phase("rescan"):
                        for payload in query(session, keys.checkpoints_query(run), timeout=5.0)[0]:
                            self.pending.offer("checkpoints query", payload)
                    last_scan = time.monotonic()
                announcement = self.pending.next(self.store, self.config.eval_every, self.config.total_steps)
                if announcement is None:
                    self._idle()
                    continue
                self._score(announcement, evaluators.names)
        except Interrupted:
            log.info("scoring of step %s stopped part-way (%s); it is scored again on restart",
                     self.scorer.scoring.get("scoring_step", "?"), self.stop.reason)
        finally:
            for declared in (subscriber, queryable, evaluators, desk):
                if declared is not None:
                    declared.undeclare()

    def _idle(self) -> None:
        best = self.store.best()
        self.heartbeats.beat({"idle": 1, "evaluated": len(self.store), "failures": self.failures,
                              "rejected": self.pending.rejections.total, "best_step": best.step if best else -1,
                              "best_score": score_of(best) if best else 0.0, **self.timer.mean_ms()})
        self.stop.wait(0.2)

    def _score(self, announcement: CheckpointAnnouncement, alive: Callable[[], Sequence[str]]) -> None:
        """Score, store and announce one checkpoint; a failure is logged and counted, never raised."""
        try:  # checked again: a symlink may have appeared since the announcement
            path = checkpoint_inside(announcement.path, self.config.checkpoint_folder)
        except WireError as error:
            self.pending.rejections.record(f"checkpoint of step {announcement.step}", error)
            return
        if not path.is_file():
            log.warning("checkpoint %s of step %d is gone (pruned?); skipped", announcement.path, announcement.step)
            return
        try:
            with self.timer.phase("load"):
                checkpoint = path.read_bytes()
                policy = load_policy(checkpoint, *self.scorer.spaces)
            # A suite takes minutes: a stop signal ends it at once instead of after planrl up's grace
            # period, when SIGKILL would leave env processes to die on their own.
            status = lambda: self.scorer.status(len(self.store))  # noqa: E731
            with self.timer.phase("evaluate"), self.heartbeats.in_background(status), self.stop.interrupting():
                metrics, records = self.scorer.score_checkpoint(policy, announcement, alive)
        except Exception as error:  # noqa: BLE001 - a broken file or a crashed env must not stop us
            self.failures += 1
            log.warning("checkpoint of step %d not evaluated (%s: %s)", announcement.step, type(error).__name__, error)
            return
        result = EvaluationResult(announcement.step, announcement.version, announcement.path, self.scorer.suite,
                                  metrics, tuple(records), time.time())
        try:
            with self.timer.phase("store"), self.store_lock:
                became_best = self.store.add(result, checkpoint)
        except OSError as error:  # a full or read-only disk: the next rescan offers it again
            self.failures += 1
            log.error("result of step %d not stored in %s: %s", result.step, self.store.directory,
                      error.strerror or error)
            return
        put(self.session, keys.evaluation(self.run, result.step), encode(result), "announcement")
        self.heartbeats.beat({"idle": 0, "evaluated": len(self.store), "last_step": result.step,
                              "last_score": score_of(result)}, force=True)
        log.info("step %d (version %d): score %.3f%s", result.step, result.version, score_of(result),
                 "  best so far" if became_best else "")

    def _answer(self, request: zenoh.Query) -> None:
        parameters = request.parameters
        with self.store_lock:
            try:
                selected = self.store.select(parameters.get("best") is not None, parameters.get("step"))
            except ValueError as error:
                request.reply_err(str(error).encode())
                return
        for result in selected:
            request.reply(request.key_expr, encode(result))
