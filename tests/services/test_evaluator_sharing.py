"""Evaluators sharing a run: the lead's book of routes, and a lead, a helper and a helper that dies
scoring one checkpoint over zenoh exactly as one evaluator alone would."""

from __future__ import annotations

import time

import pytest

from common.wire.schema import CheckpointAnnouncement
from services.evaluator.sharing import RouteBook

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
    from services.evaluator.sharing import run_number, run_of_number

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


@pytest.mark.slow
def test_a_lead_a_helper_and_a_dying_helper_score_as_one_evaluator(services, endpoint, tmp_path):
    import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
    from common.evaluation import evaluate_suite
    from common.policy import Policy, PolicyConfig
    from common.ppo.checkpoint import load_policy, save_checkpoint
    from common.ppo.update import PRESETS, Learner
    from common.ppo.vector_env import EnvFactory
    from common.wire import keys
    from common.wire.codec import decode, encode
    from common.wire.schema import RouteClaim
    from common.wire.session import query
    from services.evaluator.sharing import suite_tag
    from services.results import query_results
    from tests.services.conftest import Watcher, wait_until

    run, seed = "sharing", 100
    # The initial policy stands still: with a short blocked time each route ends within seconds.
    env = {"mode": "eval", "suite": "procedural_smoke", "evaluation_rules": {"blocked_time": 3.0}}
    probe = EnvFactory("PlanRL/Town-v0", env)()
    spaces = probe.observation_space, probe.action_space
    probe.close()
    learner = Learner(Policy.build(PolicyConfig(), *spaces), PRESETS["small"], "cpu", seed=0)
    checkpoint = save_checkpoint(tmp_path / "run" / "checkpoints", learner)
    # Two repetitions: the book numbers (route, repetition) runs, lead and helpers alike.
    _, alone = evaluate_suite(load_policy(checkpoint, *spaces), "PlanRL/Town-v0", env, 1, seed, in_process=True,
                              repetitions=2)

    wire = ["--run", run, "--mode", "client", "--connect", endpoint]
    settings = ['env_id="PlanRL/Town-v0"', 'env.mode="eval"', 'env.suite="procedural_smoke"',
                "env.evaluation_rules.blocked_time=3.0", f"seed={seed}", "num_envs=1", "repetitions=2",
                f'results_dir="{tmp_path / "run" / "evaluation"}"']
    sets = [argument for setting in settings for argument in ("--set", setting)]
    services.start("router", ["router", "--listen", endpoint])
    services.start("lead", ["evaluator", *wire, *sets])
    services.start("helper", ["evaluator", *wire, *sets, "--set", 'evaluator_id="helper"', "--set", 'role="helper"'])
    watcher = Watcher(run, endpoint)
    ghost = None
    try:
        for name in ("evaluator", "helper"):
            wait_until(lambda: watcher.status(f"evaluator/{name}").get("idle") == 1, 120, name, services.logs)
        # A third evaluator that claims a route and dies without driving it.
        ghost = watcher.session.liveliness().declare_token(keys.alive(run, "evaluator", "ghost"))
        announcement = CheckpointAnnouncement(1000, 0, str(checkpoint), time.time())
        watcher.session.put(keys.checkpoint(run, 1000), encode(announcement))
        claimed = wait_until(lambda: query(watcher.session, keys.claim_selector(run, "ghost", 1,
                                                                               suite_tag("procedural_smoke")),
                                           2.0)[0], 60, "a claim for the ghost", services.logs)
        (claim,) = [decode(payload, RouteClaim) for payload in claimed]
        assert (claim.step, claim.suite, claim.acting) == (1000, "procedural_smoke", "mode")
        wait_until(lambda: watcher.status("evaluator/helper").get("routes_driven", 0) >= 1, 120,
                   "the helper to drive a route", services.logs)
        ghost.undeclare()
        ghost = None
        (result,) = wait_until(lambda: query_results(watcher.session, run, timeout=2.0), 120, "the result",
                               services.logs)
    finally:
        if ghost is not None:
            ghost.undeclare()
        watcher.close()
    assert [dict(record) for record in result.routes] == alone
    assert [record["repetition"] for record in alone] == [0, 1] * 3 and result.metrics["repetitions"] == 2.0
    lead_log = services.log("lead")
    assert f"route {claim.route_index} (mode) of step 1000, claimed by ghost, is taken back" in lead_log, lead_log
    assert "routes driven by evaluator" in lead_log and ", helper " in lead_log, lead_log
