"""The evaluator's suite scoring on the real PlanRL env: the env's leaderboard record is what gets scored."""

import dataclasses
import json

import pytest

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.ppo.vector_env import EnvFactory
from common.sim.suites import load_suite
from common.evaluation import evaluate_suite
from common.sim.metrics import record_from_dict, record_to_dict
from common.wire.schema import EvaluationResult
from tests.standing import standing_policy

ENV = {"mode": "eval", "suite": "procedural_smoke", "evaluation_rules": {"blocked_time": 3.0}}


def test_a_standing_policy_is_scored_blocked_on_the_full_route_length():
    env = EnvFactory("PlanRL/Town-v0", ENV)()
    spaces = env.observation_space, env.action_space
    env.close()
    policy = standing_policy(*spaces)  # stands still until blocked
    summary, records = evaluate_suite(policy, "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], in_process=True)
    (record,) = records
    entry = load_suite("procedural_smoke").entries[0]
    assert record.route_id == entry.route_id and (record.route_index, record.repetition) == (0, 0)
    assert record.route_length == pytest.approx(120.0, abs=15.0)  # the suite file says about 120 m
    assert record.blocked == 1 and not record.success and record.ended_by == "blocked"
    assert record.driving_score == pytest.approx(record.route_completion * record.infraction_penalty)
    assert summary["routes"] == 1.0 and summary["driving_score"] == pytest.approx(record.driving_score)
    assert summary["ended/blocked"] == 1.0 and summary["infractions/blocked"] == 1.0
    (blocked,) = record.infractions
    assert blocked.kind == "blocked" and blocked.time == pytest.approx(3.0, abs=0.5)
    assert blocked.speed is not None and blocked.speed < 0.1  # blocked means standing
    assert record.steps > 0 and record.episode_return != 0.0 and record.failure == ""
    flat = record_to_dict(record)  # once to the wire's form, once back
    assert json.loads(flat["infractions"])[0]["kind"] == "blocked" and flat["success"] == 0
    assert flat["length"] == record.steps and record_from_dict(flat) == record
    older = {**flat, "infractions": json.dumps([{k: v for k, v in i.items() if k != "speed"}
                                                 for i in json.loads(flat["infractions"])])}
    assert record_from_dict(older).infractions[0].speed is None  # files written before speeds were kept
    EvaluationResult(1, 1, "x.pt", "procedural_smoke", summary, (flat,))  # fits the wire


def test_route_indices_outside_the_suite_are_refused():
    with pytest.raises(ValueError, match="outside suite"):
        evaluate_suite("scripted", "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[3], in_process=True)


def test_a_pool_keeps_its_env_processes_from_one_suite_to_the_next():
    from common.route_workers import RoutePool

    env = EnvFactory("PlanRL/Town-v0", ENV)()
    spaces = env.observation_space, env.action_space
    env.close()
    policy = standing_policy(*spaces)
    fresh = evaluate_suite(policy, "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0])
    with RoutePool("PlanRL/Town-v0", ENV, 1) as pool:
        first = evaluate_suite(policy, "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], pool=pool)
        processes = [worker.process.pid for worker in pool._workers]
        scripted = evaluate_suite("scripted", "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], pool=pool)
        again = evaluate_suite(policy, "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], pool=pool)
        assert [worker.process.pid for worker in pool._workers] == processes
        pool.close()  # as after a failed suite: the next one starts new workers
        after_close = evaluate_suite(policy, "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], pool=pool)
        assert after_close == first and [worker.process.pid for worker in pool._workers] != processes
    assert first == fresh == again  # a reused env drives a route exactly as a new one does
    assert scripted[1][0].route_completion > first[1][0].route_completion  # the driver did change


def _record(index: int, repetition: int, score: float, km: float = 0.1):
    from common.route_workers import failed_record

    return dataclasses.replace(failed_record(index, "", repetition), driving_score=score, route_completion=score,
                               km_driven=km, ended_by="completed", success=score == 100.0)


def test_a_summary_over_repetitions_gives_each_column_as_mean_and_spread():
    from common.evaluation import summarize_repetitions

    # two routes × three repetitions: per repetition DS 50, 75, 100
    records = [_record(0, k, score) for k, score in enumerate((0.0, 50.0, 100.0))]
    records += [_record(1, k, 100.0) for k in range(3)]
    summary = summarize_repetitions(records)
    assert summary["repetitions"] == 3.0 and summary["routes"] == 6.0
    assert summary["driving_score"] == pytest.approx(75.0)
    assert summary["driving_score/std"] == pytest.approx(25.0)  # sample std of 50, 75, 100
    assert summary["success_rate"] == pytest.approx(200.0 / 3) and summary["success_rate/std"] > 0
    assert summary["ended/completed"] == 6.0  # failure categories count every drive
    one = summarize_repetitions([_record(0, 0, 40.0)])
    assert one["repetitions"] == 1.0 and "driving_score/std" not in one and one["driving_score"] == 40.0


def test_a_repetition_is_the_same_route_with_other_traffic():
    from common.sim.suites import repetition_seed

    entry = load_suite("procedural_eval").entries[0]
    assert entry.repetition(0) is entry
    again = entry.repetition(2)
    assert again.seed == repetition_seed(entry.seed, 2) != entry.seed and again.route_id == entry.route_id
    assert (again.waypoints == entry.waypoints).all() and again.vehicles == entry.vehicles
    with pytest.raises(ValueError, match="repetition"):
        entry.repetition(-1)
    env = EnvFactory("PlanRL/Town-v0", {"mode": "eval", "suite": "procedural_eval"})()
    try:
        seen = []
        for repetition in (0, 1, 0):
            env.reset(options={"route_index": 0, "repetition": repetition})
            for _ in range(5):
                env.step(env.action_space.low * 0)
            seen.append(env.unwrapped.snapshot.vehicles.xy.round(2).tolist())
        assert seen[0] == seen[2] and seen[0] != seen[1]
    finally:
        env.close()


def test_each_route_is_driven_once_per_repetition_with_its_own_seed():
    records = evaluate_suite("scripted", "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], in_process=True,
                             repetitions=2)[1]
    assert [(r.route_index, r.repetition) for r in records] == [(0, 0), (0, 1)]
    with pytest.raises(ValueError, match="repetitions"):
        evaluate_suite("scripted", "PlanRL/Town-v0", ENV, num_envs=1, seed=0, routes=[0], repetitions=0)
