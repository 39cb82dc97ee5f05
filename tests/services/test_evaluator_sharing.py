"""Evaluators sharing a run: a lead, a helper and a helper that dies score one checkpoint over zenoh
exactly as one evaluator alone would (the book's logic: tests/evaluator/test_route_book.py)."""

from __future__ import annotations

import time

import pytest

from common.wire.schema import CheckpointAnnouncement


@pytest.mark.slow
def test_a_lead_a_helper_and_a_dying_helper_score_as_one_evaluator(services, endpoint, tmp_path):
    import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
    from common.evaluation import evaluate_suite
    from common.ppo.checkpoint import load_policy, save_checkpoint
    from common.ppo.update import PRESETS, Learner
    from common.ppo.vector_env import EnvFactory
    from common.sim.metrics import record_from_dict
    from common.wire import keys
    from common.wire.codec import decode, encode
    from common.wire.schema import RouteClaim
    from common.wire.session import query
    from common.evaluator.book import suite_tag
    from services.results import query_results
    from tests.services.conftest import Watcher, wait_until
    from tests.standing import standing_policy

    run, seed = "sharing", 100
    # A standing policy: with a short blocked time each route ends within seconds.
    env = {"mode": "eval", "suite": "procedural_smoke", "evaluation_rules": {"blocked_time": 3.0}}
    probe = EnvFactory("PlanRL/Town-v0", env)()
    spaces = probe.observation_space, probe.action_space
    probe.close()
    learner = Learner(standing_policy(*spaces), PRESETS["small"], "cpu", seed=0)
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
    assert [record_from_dict(record) for record in result.routes] == alone
    assert [record.repetition for record in alone] == [0, 1] * 3 and result.metrics["repetitions"] == 2.0
    lead_log = services.log("lead")
    assert f"route {claim.route_index} (mode) of step 1000, claimed by ghost, is taken back" in lead_log, lead_log
    assert "routes driven by evaluator" in lead_log and ", helper " in lead_log, lead_log
