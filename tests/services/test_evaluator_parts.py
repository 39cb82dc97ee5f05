"""The evaluator's durable store (best within the budget, restart without re-evaluation) and its
deterministic scoring of a policy on parallel envs."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import torch
from gymnasium.vector import AutoresetMode

from common.policy import Policy, PolicyConfig
from common.ppo.vector_env import EnvFactory
from common.wire.schema import EvaluationResult
from common.evaluation import evaluate, run_episodes
from common.results import ResultStore, format_table, score_of
from tests.services.conftest import TOY_ENV


def result(step: int, score: float, checkpoint: str = "/nowhere.pt") -> EvaluationResult:
    return EvaluationResult(step, step // 100, checkpoint, "toy", {"mean_return": score}, ({"episode": 0},), 1.0)


def test_store_keeps_the_best_within_the_budget_and_survives_restarts(tmp_path):
    store = ResultStore(tmp_path / "evaluation", step_budget=1000)
    assert store.best() is None
    assert store.add(result(100, 1.0))
    # The checkpoint file may be pruned by now: best.pt comes from the bytes that were scored.
    assert store.add(result(500, 3.0, str(tmp_path / "pruned.pt")), b"weights")
    assert not store.add(result(900, 2.0), b"other weights")
    assert not store.add(result(1500, 9.0)), "beyond the step budget, it cannot be the best"
    assert store.best().step == 500 and (tmp_path / "evaluation" / "best.pt").read_bytes() == b"weights"
    with store.path.open("a") as stream:
        stream.write('{"step": 2000, "vers')  # the process died mid-line
    reopened = ResultStore(tmp_path / "evaluation", step_budget=1000)
    assert [r.step for r in reopened.all()] == [100, 500, 900, 1500]
    assert 500 in reopened and 2000 not in reopened
    assert score_of(reopened.best()) == 3.0


def test_each_stored_result_names_its_commit_and_the_scored_bytes(tmp_path):
    import hashlib
    import json
    import subprocess
    from pathlib import Path

    store = ResultStore(tmp_path / "evaluation", step_budget=1000)
    store.add(result(100, 1.0), b"weights")
    store.add(result(200, 0.5))
    first, second = [json.loads(line) for line in store.path.read_text().splitlines()]
    assert first["policy_sha256"] == hashlib.sha256(b"weights").hexdigest() and second["policy_sha256"] is None
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    assert first["commit"].removesuffix("+dirty") == commit
    assert [r.step for r in ResultStore(tmp_path / "evaluation", step_budget=1000).all()] == [100, 200]


def test_results_of_another_world_or_suite_stay_on_file_but_do_not_compete(tmp_path):
    older = ResultStore(tmp_path / "evaluation", step_budget=1000, suite="toy", world=2)
    assert older.add(result(100, 9.0), b"old world")
    store = ResultStore(tmp_path / "evaluation", step_budget=1000, suite="toy", world=3)
    assert store.best() is None and [r.step for r in store.all()] == [100]
    assert store.add(result(200, 1.0), b"new world"), "the first score in a new world is its best"
    assert store.best().step == 200 and (tmp_path / "evaluation" / "best.pt").read_bytes() == b"new world"
    assert store.select(best=True)[0].step == 200
    other_suite = dataclasses.replace(result(300, 5.0), suite="harder")
    assert not store.add(other_suite) and store.best().step == 200
    reopened = ResultStore(tmp_path / "evaluation", step_budget=1000, suite="harder", world=3)
    assert reopened.best().step == 300 and 100 in reopened and 200 in reopened


def toy_policy_and_envs(count: int):
    """A seeded untrained policy of the toy env, and a maker of ``count`` of its envs in this process."""
    torch.manual_seed(0)
    probe = EnvFactory(TOY_ENV)()
    policy = Policy.build(PolicyConfig(), probe.observation_space, probe.action_space)
    probe.close()

    def make_envs():
        return gym.vector.SyncVectorEnv([EnvFactory(TOY_ENV)] * count, autoreset_mode=AutoresetMode.DISABLED)

    return policy, make_envs


def test_scoring_is_deterministic_and_counts_every_episode():
    policy, make_envs = toy_policy_and_envs(3)
    metrics, records = evaluate(policy, make_envs, "toy", episodes=7, seed=50)
    assert [r["episode"] for r in records] == list(range(7)) and metrics["episodes"] == 7
    assert [r["seed"] for r in records] == list(range(50, 57))
    envs = make_envs()
    again = run_episodes(policy, envs, episodes=7, seed=50)
    envs.close()
    assert again == records, "the same policy and seeds must score the same"
    assert abs(metrics["mean_return"] - sum(r["return"] for r in records) / 7) < 1e-9
    assert all(1 <= r["length"] <= 25 for r in records)


def test_sampled_scoring_repeats_for_a_seed_and_differs_from_the_mode():
    policy, make_envs = toy_policy_and_envs(2)
    _, mode = evaluate(policy, make_envs, "toy", episodes=4, seed=50)
    _, sampled = evaluate(policy, make_envs, "toy", episodes=4, seed=50, sample=True)
    _, again = evaluate(policy, make_envs, "toy", episodes=4, seed=50, sample=True)
    assert sampled == again and [r["return"] for r in sampled] != [r["return"] for r in mode]


def test_the_results_table_shows_sampled_scores_beside_the_modes():

    scored = EvaluationResult(100, 1, "/c.pt", "procedural_eval",
                              {"driving_score": 12.0, "route_completion": 30.0, "sampled/driving_score": 41.5}, (), 1.0)
    header, row = format_table([scored], best_step=100).splitlines()[:2]
    assert "DS % sampled" in header and "RC % sampled" not in header and "41.5" in row


def test_the_results_table_shows_the_spread_over_repetitions():
    scored = EvaluationResult(100, 1, "/c.pt", "procedural_eval",
                              {"driving_score": 60.0, "driving_score/std": 4.5, "route_completion": 90.0}, (), 1.0)
    _, row = format_table([scored]).splitlines()[:2]
    assert "60.0±4.5" in row and "90.0 " in row + " "
