"""The lead evaluator's book of one checkpoint's routes: each claimed once, the first record counts, the
claims of gone or slow helpers taken back."""

from __future__ import annotations

import time

from common.evaluator.book import RouteBook, run_number, run_of_number
from common.wire.schema import CheckpointAnnouncement

CHECKPOINT = CheckpointAnnouncement(5000, 3, "/runs/x/checkpoints/checkpoint_000000003.pt", 0.0)


def book(routes: int = 3, timeout: float = 60.0) -> RouteBook:
    return RouteBook(CHECKPOINT, "procedural_smoke", ("mode", "sampled"), routes, seed=7, lead="lead",
                     claim_timeout_s=timeout)


def test_routes_are_claimed_once_each_mode_first_and_the_first_record_counts():
    routes = book()
    first = routes.claim("helper-a", 2)
    assert [(c.acting, c.route_index, c.seed, c.step) for c in first] == [("mode", 0, 7, 5000), ("mode", 1, 7, 5000)]
    assert [(c.acting, c.route_index) for c in routes.claim("lead", 5, "mode")] == [("mode", 2)]
    assert routes.claim("lead", 1, "mode") == []  # every mode route is out
    assert routes.record("mode", 0, "helper-a", {"driving_score": 1.0})
    assert not routes.record("mode", 0, "helper-b", {"driving_score": 2.0})  # late duplicate after a retake
    assert not routes.record("mode", 3, "helper-a", {}) and not routes.record("other", 0, "helper-a", {})
    assert routes.recorded("mode") == 1 and not routes.done("mode")
    routes.record("mode", 1, "helper-a", {"driving_score": 0.5})
    routes.record("mode", 2, "lead", {"driving_score": 0.0})
    assert routes.done("mode") and not routes.done("sampled")
    assert [r["driving_score"] for r in routes.records("mode")] == [1.0, 0.5, 0.0]
    assert routes.driven_by == {"helper-a": 2, "lead": 1}


def test_run_numbers_name_each_route_and_repetition_once():
    numbers = [run_number(index, repetition, 3) for repetition in range(2) for index in range(3)]
    assert numbers == list(range(6))
    assert [run_of_number(number, 3) for number in numbers] == [(i, k) for k in range(2) for i in range(3)]


def test_claims_of_a_gone_or_slow_helper_are_taken_back_and_the_leads_never():
    routes = book(timeout=0.2)
    routes.claim("dead", 1)
    routes.claim("slow", 1)
    routes.claim("lead", 1)
    assert routes.retake(lambda: ["slow"]) == 1  # dead's token is gone
    assert [(c.acting, c.route_index) for c in routes.claim("lead", 1)] == [("mode", 0)]  # put back first
    time.sleep(0.3)
    assert routes.retake(lambda: ["slow"]) == 1 and routes.retaken == 2  # slow took longer than the timeout
    assert [c.route_index for c in routes.claim("other", 1)] == [1]
