"""The lead evaluator's book of one checkpoint's routes, and its part in driving them.

The lead scores a checkpoint route by route: every route of its suite once per way of acting (the mode,
and sampled actions). Its own env pool takes routes from the checkpoint's ``RouteBook`` whenever a worker
is free, and helper evaluators claim the others over zenoh (services/evaluator/sharing.py).
A claim goes back to the book, to be driven by whoever asks next, when its helper's liveliness token is
gone (a helper that died) or after ``claim_timeout_s`` (one that hangs, or could not read the file).
A record for a route already recorded (a slow helper after a retake) is dropped: the first one counts.
A route is reset with the same seed whoever drives it, so where it was driven does not change its score.
With repetitions a book holds every (route, repetition) drive as one numbered run, repetition-major
(``run_number``); claims and scores carry that number as their ``route_index``.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Sequence

from common.evaluation import suite_record
from common.route_workers import DriverSpec, RoutePool
from common.sim.metrics import RouteRecord
from common.stop import Interrupted
from common.wire.schema import CheckpointAnnouncement, RouteClaim

log = logging.getLogger("planrl.evaluator")


class RouteBook:
    """Which routes of one checkpoint are claimed by whom, and the records that came back. Thread-safe:
    zenoh's callbacks claim and record while the lead's loop drives."""

    def __init__(self, checkpoint: CheckpointAnnouncement, suite: str, actings: Sequence[str], routes: int,
                 seed: int, lead: str, claim_timeout_s: float) -> None:
        self.checkpoint, self.suite, self.actings, self.routes, self.seed = checkpoint, suite, tuple(actings), routes, seed
        self.lead, self.claim_timeout_s = lead, claim_timeout_s
        self._open = [(acting, index) for acting in self.actings for index in range(routes)]
        self._claims: dict[tuple[str, int], tuple[str, float]] = {}
        self._records: dict[tuple[str, int], RouteRecord] = {}
        self.driven_by: collections.Counter[str] = collections.Counter()
        self.retaken = 0
        self._lock = threading.Lock()

    def claim(self, evaluator: str, count: int, acting: str | None = None) -> list[RouteClaim]:
        """Up to ``count`` open routes (of ``acting`` only, if given), now claimed by ``evaluator``."""
        with self._lock:
            taken = [item for item in self._open if acting is None or item[0] == acting][:count]
            now = time.monotonic()
            for item in taken:
                self._open.remove(item)
                self._claims[item] = (evaluator, now)
        step, version, path = self.checkpoint.step, self.checkpoint.version, self.checkpoint.path
        return [RouteClaim(step, version, path, self.suite, acting, index, self.seed) for acting, index in taken]

    def record(self, acting: str, index: int, evaluator: str, record: RouteRecord) -> bool:
        """Keep the record of a claimed route; False when it was recorded already or is not of this book."""
        item = (acting, index)
        with self._lock:
            if item in self._records or not (acting in self.actings and 0 <= index < self.routes):
                return False
            self._records[item] = record
            self._claims.pop(item, None)
            if item in self._open:
                self._open.remove(item)
            self.driven_by[evaluator] += 1
            return True

    def retake(self, alive: Callable[[], Sequence[str]]) -> int:
        """Put back the claims of helpers that are gone or took longer than the timeout; how many."""
        names, now = set(alive()), time.monotonic()
        with self._lock:
            lost = [item for item, (who, since) in self._claims.items()
                    if who != self.lead and (who not in names or now - since > self.claim_timeout_s)]
            for item in lost:
                who, _ = self._claims.pop(item)
                self._open.insert(0, item)
                log.warning("route %d (%s) of step %d, claimed by %s, is taken back", item[1], item[0],
                            self.checkpoint.step, who)
            self.retaken += len(lost)
        return len(lost)

    def done(self, acting: str) -> bool:
        return self.recorded(acting) == self.routes

    def recorded(self, acting: str) -> int:
        with self._lock:
            return sum(item[0] == acting for item in self._records)

    def records(self, acting: str) -> list[RouteRecord]:
        """The records of ``acting`` in route order (all must be in)."""
        with self._lock:
            return [self._records[(acting, index)] for index in range(self.routes)]


def run_number(index: int, repetition: int, routes: int) -> int:
    """The book's number of route ``index`` in ``repetition`` of a suite of ``routes`` routes."""
    return repetition * routes + index


def run_of_number(number: int, routes: int) -> tuple[int, int]:
    """(route index, repetition) of a book's run ``number``."""
    return number % routes, number // routes


def suite_tag(suite: str) -> str:
    """A short key-safe name of a suite: a helper asks only for routes of its own suite, since a run may
    have one lead evaluator per suite."""
    return f"{zlib.crc32(suite.encode()):08x}"


def drive_book(book: RouteBook, acting: str, spec: DriverSpec, pool: RoutePool, entries: Sequence,
               alive: Callable[[], Sequence[str]], wait: Callable[[float], bool],
               on_record: Callable[[RouteRecord], None]) -> list[RouteRecord]:
    """The lead's part: drive open routes of ``acting`` with ``pool`` until every route of it has a
    record, from here or from a helper; the records by route, then repetition. ``wait(seconds)`` sleeps while
    helpers drive the last routes, True when the evaluator is stopping."""

    def open_routes() -> Iterator[int]:
        while True:
            book.retake(alive)
            claims = book.claim(book.lead, 1, acting)
            if not claims:
                return
            yield run_of_number(claims[0].route_index, len(entries))

    while not book.done(acting):
        for record in pool.drive(spec, open_routes(), book.seed):
            record = suite_record(record, entries)
            number = run_number(record.route_index, record.repetition, len(entries))
            if book.record(acting, number, book.lead, record):
                on_record(record)
        if not book.done(acting) and wait(0.2):  # the rest is with helpers: wait for them, or for a retake
            raise Interrupted("stopped while helpers drove")
    return sorted(book.records(acting), key=lambda record: (record.route_index, record.repetition))
