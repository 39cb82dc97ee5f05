"""Evaluators sharing one run over zenoh: the lead's claim desk, and a helper's loop.

The lead evaluator (role "lead", the one with the results file) keeps a ``RouteBook`` of the checkpoint
it scores (common/evaluator/book.py); its ``claim`` queryable hands open routes to helper evaluators
(role "helper", on this machine or others) that ask for as many routes as they have env processes. A
helper reads the checkpoint from its own view of the shared checkpoint folder, drives its routes and
publishes one ``RouteScore`` each; the lead merges them into one result.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from common.evaluation import suite_record
from common.evaluator.book import RouteBook, run_number, run_of_number, suite_tag
from common.ppo.checkpoint import load_policy
from common.route_workers import DriverSpec, RoutePool
from common.sim.metrics import record_from_dict, record_to_dict
from common.wire import keys
from common.wire.codec import Rejections, decode, encode
from common.wire.schema import RouteClaim, RouteScore, WireError
from common.wire.session import declare_publisher, query

log = logging.getLogger("planrl.evaluator")


class ClaimDesk:
    """The lead's side of the wire: the ``claim`` queryable answers from the current book (``current()``,
    None between checkpoints), and helpers' RouteScores are recorded into it."""

    def __init__(self, session: zenoh.Session, run: str, current: Callable[[], RouteBook | None]) -> None:
        self._current = current
        self.rejections = Rejections()
        self._queryable = session.declare_queryable(keys.route_claims(run), self._answer, complete=True)
        self._scores = session.declare_subscriber(keys.route_scores(run), self._on_score)

    def _answer(self, query: zenoh.Query) -> None:
        book, parameters = self._current(), query.parameters
        evaluator, count = parameters.get("evaluator"), parameters.get("routes") or "1"
        if book is None or not evaluator or not count.isdigit() or parameters.get("suite") != suite_tag(book.suite):
            return
        for claim in book.claim(evaluator, int(count)):
            query.reply(query.key_expr, encode(claim))

    def _on_score(self, sample: zenoh.Sample) -> None:
        try:
            score = decode(sample.payload.to_bytes(), RouteScore)
            record = record_from_dict(score.record)
        except (WireError, TypeError, ValueError, KeyError) as error:  # a record that is no RouteRecord too
            self.rejections.record(str(sample.key_expr), error)
            return
        book = self._current()
        if book is not None and (score.step, score.suite) == (book.checkpoint.step, book.suite):
            book.record(score.acting, score.route_index, score.evaluator, record)

    def undeclare(self) -> None:
        self._queryable.undeclare()
        self._scores.undeclare()


def run_helper(session: zenoh.Session, run: str, me: str, suite: str, pool: RoutePool, entries: Sequence,
               spaces: tuple, checkpoint_inside: Callable[[str], Path], stop: Any, heartbeats: Any) -> None:
    """A helper's loop: claim as many routes of ``suite`` as ``pool`` has workers, drive them, publish
    their records."""
    publisher = declare_publisher(session, keys.route_score(run, me), "announcement")
    policies: dict[int, Any] = {}  # the checkpoint being driven: its routes come in several claims
    status: dict[str, float | int | str] = {"role": "helper", "idle": 1, "routes_driven": 0}
    try:
        while not stop.is_set():
            claims = []
            for payload in query(session, keys.claim_selector(run, me, pool.size, suite_tag(suite)), 5.0)[0]:
                try:
                    claims.append(decode(payload, RouteClaim))
                except WireError as error:
                    log.warning("claim refused: %s", error)
            if not claims:
                status.update(idle=1)
                heartbeats.beat(status)
                stop.wait(1.0)
                continue
            groups: dict[tuple[int, str], list[RouteClaim]] = collections.defaultdict(list)
            for claim in claims:
                groups[(claim.step, claim.acting)].append(claim)
            for (step, acting), group in groups.items():
                try:
                    if step not in policies:
                        policies = {step: load_policy(checkpoint_inside(group[0].checkpoint).read_bytes(), *spaces)}
                except (OSError, WireError, ValueError, RuntimeError) as error:
                    log.warning("step %d not driven (%s); the lead takes its routes back", step, error)
                    continue
                spec = DriverSpec.of(policies[step], sample=acting == "sampled")
                status.update(idle=0, scoring_step=step, acting=acting, routes_total=len(group), routes_done=0)
                heartbeats.beat(status, force=True)
                with heartbeats.in_background(lambda: dict(status)):
                    runs = [run_of_number(claim.route_index, len(entries)) for claim in group]
                    for record in pool.drive(spec, runs, group[0].seed):
                        record = suite_record(record, entries)
                        number = run_number(record.route_index, record.repetition, len(entries))
                        publisher.put(encode(RouteScore(step, suite, acting, number, me, record_to_dict(record))))
                        status.update(routes_done=int(status["routes_done"]) + 1,
                                      routes_driven=int(status["routes_driven"]) + 1)
                log.info("drove %d route(s) of step %d (%s)", len(group), step, acting)
    finally:
        publisher.undeclare()
