"""The evaluator's suite scoring on the real PlanRL env: the env's leaderboard record is what gets scored."""

import gymnasium as gym
import pytest
from gymnasium.vector import AutoresetMode

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.policy import Policy, PolicyConfig
from common.ppo.vector_env import EnvFactory
from common.sim.suites import load_suite
from common.evaluation import evaluate_suite, route_record

ENV = {"mode": "eval", "suite": "procedural_smoke", "evaluation_rules": {"blocked_time": 3.0}}


def test_a_standing_policy_is_scored_blocked_on_the_full_route_length():
    factory = EnvFactory("PlanRL/Town-v0", ENV)
    env = factory()
    spaces = env.observation_space, env.action_space
    env.close()
    policy = Policy.build(PolicyConfig(), *spaces).eval()
    # The initial policy's mode asks for almost no acceleration, so the car stands still until blocked.

    def make_route_envs(indices):
        factories = [EnvFactory("PlanRL/Town-v0", {**ENV, "route_index": index}) for index in indices]
        return gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED)

    summary, records = evaluate_suite(policy, make_route_envs, routes=1, num_envs=1, seed=0)
    (record,) = records
    entry = load_suite("procedural_smoke").entries[0]
    assert record["route_id"] == entry.route_id
    assert record["route_length"] == pytest.approx(120.0, abs=15.0)  # the suite file says about 120 m
    assert record["blocked"] == 1 and record["success"] == 0
    assert record["driving_score"] == pytest.approx(record["route_completion"] * record["infraction_penalty"])
    assert summary["routes"] == 1.0 and summary["driving_score"] == pytest.approx(record["driving_score"])


def test_a_record_without_the_envs_route_record_is_refused():
    with pytest.raises(ValueError, match="no route record"):
        route_record({"episode": 0, "return": 0.0})
