"""The rollout service end to end: real router, learner, actors and evaluator processes on 127.0.0.1.

One scenario, in the order a real run meets these things: actors -> learner -> weights back to the
actors (versions rise); an env crash inside an actor; bad messages; kill -9 of an actor (the learner
goes on, the restarted actor rejoins); kill -9 of the learner (it resumes from its checkpoint); the
evaluator answering queries with real results, and not re-evaluating after a kill -9 and restart.
"""

from __future__ import annotations

import dataclasses
import json
import math

import msgpack
import numpy as np
import pytest

from common.ppo.checkpoint import latest_checkpoint
from common.wire import keys
from common.wire.codec import encode, pack_array
from common.wire.schema import Rollout
from services.results import query_results
from tests.services.conftest import CRASHING_ENV, TINY_PPO, TOY_ENV, Watcher, toy_segment, wait_until

RUN = "e2e"


def sets(*pairs: str) -> list[str]:
    return [argument for pair in pairs for argument in ("--set", pair)]


def bad_payloads() -> list[bytes]:
    """Garbage, another rollout version, a NaN reward, and observations of the wrong shape."""
    good = toy_segment(actor_id="intruder")
    envelope = msgpack.unpackb(encode(good))
    other_version = {**envelope, "version": Rollout.VERSION + 1}
    nan_reward = {**envelope, "body": {**envelope["body"], "rewards": pack_array(np.full(good.length, np.nan, np.float32))}}
    wrong_shape = dataclasses.replace(good, observations={"obs": np.zeros((good.length, 5), np.float32)})
    return [b"\x00garbage", msgpack.packb(other_version), msgpack.packb(nan_reward), encode(wrong_shape)]


@pytest.mark.slow
def test_actors_learner_evaluator_survive_crashes(services, endpoint, tmp_path):
    run_dir = tmp_path / "run"
    results_dir = run_dir / "evaluation"  # beside the checkpoints: the evaluator reads only <run>/checkpoints
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    learner_argv = ["learner", *wire, *sets(f'env_id="{TOY_ENV}"', f'run_dir="{run_dir}"', *TINY_PPO,
                                           "torch_threads=1")]
    actor_argv = {
        name: ["actor", *wire, *sets(f'actor_id="{name}"', f'env_id="{env}"', "in_process=true",
                                     "segment_length=32", "num_envs=2")]
        for name, env in (("actor-0", TOY_ENV), ("actor-1", CRASHING_ENV))
    }
    evaluator_argv = ["evaluator", *wire, *sets(f'env_id="{TOY_ENV}"', f'results_dir="{results_dir}"',
                                               "in_process=true", "episodes=4", "rescan_seconds=1.0")]
    services.start("router", ["router", "--listen", endpoint])
    services.start("learner", learner_argv)
    for name, argv in actor_argv.items():
        services.start(name, argv)
    services.start("evaluator", evaluator_argv)
    watcher = Watcher(RUN, endpoint)
    learner = lambda: watcher.status("learner/learner")  # noqa: E731
    try:
        # actors -> learner -> weights back: the actors act with a version the learner made.
        wait_until(lambda: learner().get("version", 0) >= 2 and learner().get("actors") == 2, 90,
                   "two updates with two actors", services.logs)
        wait_until(lambda: watcher.status("actor/actor-0").get("version", 0) >= 1, 30,
                   "actor-0 acting with learned weights", services.logs)
        # The crashing env raised inside actor-1, which restarted its envs and went on publishing.
        wait_until(lambda: watcher.status("actor/actor-1").get("env_restarts", 0) >= 1, 30,
                   "actor-1 to restart its crashed env", services.logs)
        segments_after_crash = watcher.status("actor/actor-1")["segments"]
        wait_until(lambda: watcher.status("actor/actor-1")["segments"] > segments_after_crash, 30,
                   "actor-1 publishing after the crash", services.logs)

        # Bad messages are rejected and counted; the learner keeps updating.
        publisher = watcher.publisher(keys.rollout(RUN, "intruder"), "experience")
        for payload in bad_payloads():
            publisher.put(payload)
        version = learner()["version"]
        wait_until(lambda: learner().get("rejected", 0) >= 4 and learner()["version"] > version, 60,
                   "4 rejections and a further update", services.logs)
        # Four reasons from one source: each logged, not only the first.
        assert services.log("learner").count("rejected message #") >= 4, services.log("learner")

        # kill -9 an actor: the learner goes on with the other; the restarted one rejoins.
        services.kill9("actor-1")
        wait_until(lambda: learner().get("actors") == 1, 30, "the learner to see one actor", services.logs)
        version = learner()["version"]
        wait_until(lambda: learner()["version"] >= version + 2, 60, "updates with one actor", services.logs)
        services.start("actor-1", actor_argv["actor-1"])
        wait_until(lambda: learner().get("actors") == 2, 60, "actor-1 to rejoin", services.logs)
        wait_until(lambda: watcher.status("actor/actor-1").get("segments", 0) >= 2, 60,
                   "the restarted actor-1 publishing", services.logs)

        # kill -9 the learner: it resumes from its newest checkpoint and continues the version count.
        services.kill9("learner")
        checkpointed = int(latest_checkpoint(run_dir / "checkpoints").stem.split("_")[1])
        watcher.latest.pop("learner/learner", None)
        services.start("learner", learner_argv)
        wait_until(lambda: "resumed from" in services.log("learner"), 60, "the learner to resume", services.logs)
        wait_until(lambda: learner().get("version", -1) > checkpointed, 60,
                   f"an update after version {checkpointed}", services.logs)

        # The evaluator answers with real results; restarted after kill -9, it evaluates nothing twice.
        results = wait_until(lambda: query_results(watcher.session, RUN, timeout=5.0), 60, "evaluation results",
                             services.logs)
        assert all(math.isfinite(r.metrics["mean_return"]) and r.metrics["episodes"] == 4 for r in results)
        best = query_results(watcher.session, RUN, "best", timeout=5.0)
        assert len(best) == 1 and best[0].metrics["mean_return"] == max(r.metrics["mean_return"] for r in results)
        assert query_results(watcher.session, RUN, f"step={results[0].step}", timeout=5.0)[0].step == results[0].step
        services.kill9("evaluator")
        steps_before = [json.loads(line)["step"] for line in (results_dir / "results.jsonl").read_text().splitlines()]
        services.start("evaluator", evaluator_argv)
        wait_until(lambda: watcher.status("evaluator/evaluator").get("evaluated", 0) >= len(steps_before)
                   and len(query_results(watcher.session, RUN, timeout=5.0)) >= len(steps_before), 60,
                   "the restarted evaluator to serve the stored results", services.logs)
        steps_after = [json.loads(line)["step"] for line in (results_dir / "results.jsonl").read_text().splitlines()]
        assert steps_after[: len(steps_before)] == steps_before
        assert len(set(steps_after)) == len(steps_after), "a checkpoint was evaluated twice"
    finally:
        watcher.close()
