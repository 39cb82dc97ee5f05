"""``planrl serial``: the actor, learner and evaluator parts wired in one process, without zenoh.

    planrl serial --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 8192 --run-dir runs/serial

For debugging and tests. The same parts the services build (RolloutCollector, the wire codec, the
learner's SegmentIntake of common.ppo.intake, the training loop of common.ppo.training, checkpoints,
scoring, common.results' ResultStore), run in the services' order, with every message encoded and
decoded as on the wire but handed over by a function call: the acting policy is a separate network that
only ever sees decoded Weights messages, as an actor's does.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from common.env_id import DEFAULT_ENV_ID
from common.policy import Policy, PolicyConfig
from common.ppo.checkpoint import load_policy
from common.ppo.intake import SegmentIntake, observation_spec
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import Segment
from common.ppo.training import Checkpoints, Hooks, Training, seed_everything
from common.ppo.vector_env import EnvFactory, make_vector_env
from common.ppo.update import PRESETS, Learner
from common.wire.codec import decode, encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult, Rollout, Weights
from common.wire.tensors import state_dict_from_weights, weights_from_state_dict
from common.evaluation import evaluate
from common.results import ResultStore, format_table, score_of


def run_serial(env_id: str, total_steps: int, run_dir: Path, num_envs: int = 2, segment_length: int = 64,
               preset: str = "small", samples_per_update: int | None = None, episodes: int = 4,
               seed: int = 0) -> ResultStore:
    """Train until ``total_steps``, evaluating every checkpoint; returns the evaluator's store."""
    seed_everything(seed)
    ppo = PRESETS[preset]
    if samples_per_update is not None:
        ppo = dataclasses.replace(ppo, samples_per_update=samples_per_update)
    envs = make_vector_env(env_id, num_envs, asynchronous=False)
    spaces = envs.single_observation_space, envs.single_action_space
    learner = Learner(Policy.build(PolicyConfig(), *spaces), ppo, "cpu", seed=seed)
    acting = Policy.build(PolicyConfig(), *spaces).eval()
    intake = SegmentIntake(observation_spec(spaces[0]), spaces[1].shape[0], max_policy_lag=1)
    store = ResultStore(run_dir / "evaluation", step_budget=total_steps)
    collector = RolloutCollector(envs, acting, segment_length, actor_id="serial", seed=seed)

    def broadcast() -> None:  # learner -> actor
        weights = decode(encode(weights_from_state_dict(learner.policy.state_dict(), learner.update_count)), Weights)
        acting.load_state_dict(state_dict_from_weights(weights))
        collector.policy_version = weights.version

    def take(version: int) -> list[Segment] | None:  # actor -> learner
        for segment in collector.collect():
            intake.offer("serial", encode(Rollout.of(segment)))
        return intake.take(version, ppo.samples_per_update, timeout=0.0)

    class Wiring(Hooks):
        def checkpointed(self, path: Path) -> None:  # learner -> evaluator
            announcement = decode(encode(CheckpointAnnouncement(learner.env_steps, learner.update_count, str(path),
                                                                time.time())), CheckpointAnnouncement)
            checkpoint = path.read_bytes()
            make_envs = functools.partial(gym.vector.SyncVectorEnv, [EnvFactory(env_id)] * num_envs,
                                          autoreset_mode=AutoresetMode.DISABLED)
            metrics, records = evaluate(load_policy(checkpoint, *spaces), make_envs, env_id, episodes, seed + 100_000)
            store.add(EvaluationResult(announcement.step, announcement.version, announcement.path, env_id, metrics,
                                       tuple(records), time.time()), checkpoint)

        def updated(self, segments: list[Segment], metrics: dict[str, float]) -> None:
            broadcast()
            print(f"version {learner.update_count}  env steps {learner.env_steps}  "
                  f"score {score_of(store.all()[-1]):.3f}  approx kl {metrics['approx_kl']:.4f}", file=sys.stderr)

    try:
        broadcast()
        Training(learner, Checkpoints(run_dir / "checkpoints"), total_steps).run(take, Wiring(), save_first=True)
    finally:
        envs.close()
    return store


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl serial", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default=DEFAULT_ENV_ID, help=f"gymnasium env id (default {DEFAULT_ENV_ID})")
    parser.add_argument("--steps", type=int, default=100_000, help="env-step budget (default 100000)")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/serial"), help="checkpoints and results")
    parser.add_argument("--num-envs", type=int, default=2, help="envs stepped in this process (default 2)")
    parser.add_argument("--segment-length", type=int, default=64, help="steps per segment (default 64)")
    parser.add_argument("--preset", choices=tuple(PRESETS), default="small", help="PPO preset (default small)")
    parser.add_argument("--samples-per-update", type=int, help="override the preset's samples per update")
    parser.add_argument("--episodes", type=int, default=4, help="evaluation episodes per checkpoint (default 4)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    store = run_serial(args.env_id, args.steps, args.run_dir, args.num_envs, args.segment_length, args.preset,
                       args.samples_per_update, args.episodes, args.seed)
    best = store.best()
    print(format_table(store.all(), best.step if best else None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
