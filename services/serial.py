"""``planrl serial``: the actor, learner and evaluator parts wired in one process, without zenoh.

    planrl serial --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 8192 --run-dir runs/serial
    planrl serial --config runs/up/run.toml --run-dir runs/serial2    # an up run's env, preset, network, PPO

Its settings are a RunConfig (common/run_config.py, the file ``planrl up`` reads and writes), so a run here
has the env, network and PPO schedule an up run with the same options would have; its processes and
evaluation are serial's own (``--num-envs``, ``--segment-length``, ``--episodes``, ``--seed``).

For debugging and tests. The same parts the services build (RolloutCollector, the wire codec, the
learner's SegmentIntake of common.ppo.intake, the training loop of common.ppo.training, checkpoints,
scoring, common.results' ResultStore), run in the services' order, with every message encoded and
decoded as on the wire but handed over by a function call: the acting policy is a separate network that
only ever sees decoded Weights messages, as an actor's does.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from common.cli_options import add_options, given_overrides
from common.config import ConfigError
from common.policy import Policy
from common.ppo.checkpoint import load_policy
from common.ppo.intake import SegmentIntake, observation_spec
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import Segment
from common.ppo.training import Checkpoints, Hooks, Training, seed_everything
from common.ppo.vector_env import EnvFactory, make_vector_env
from common.ppo.update import Learner
from common.run_config import RunConfig
from common.wire.codec import decode, encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult
from common.wire.tensors import policy_from_bytes, policy_to_bytes, state_dict_from_weights
from common.evaluation import evaluate
from common.results import ResultStore, format_table, score_of


def run_serial(run: RunConfig, num_envs: int = 2, segment_length: int = 64, episodes: int = 4,
               seed: int = 0) -> ResultStore:
    """Train until ``run.total_steps``, evaluating every checkpoint; returns the evaluator's store."""
    seed_everything(seed)
    env_id, ppo, run_dir = run.env.id, run.ppo, Path(run.run_dir)
    envs = make_vector_env(env_id, num_envs, run.env.settings, asynchronous=False)
    spaces = envs.single_observation_space, envs.single_action_space
    learner = Learner(Policy.build(run.policy, *spaces), ppo, "cpu", seed=seed)
    acting = Policy.build(run.policy, *spaces).eval()
    intake = SegmentIntake(observation_spec(spaces[0]), spaces[1].shape[0], max_policy_lag=1)
    store = ResultStore(run_dir / "evaluation", step_budget=run.total_steps)
    collector = RolloutCollector(envs, acting, segment_length, actor_id="serial", seed=seed)

    def broadcast() -> None:  # learner -> actor
        weights = policy_from_bytes(policy_to_bytes(learner.policy.state_dict(), learner.policy.config,
                                                    learner.update_count, learner.env_steps))
        acting.load_state_dict(state_dict_from_weights(weights))
        collector.policy_version = weights.version

    def take(version: int) -> list[Segment] | None:  # actor -> learner
        for segment in collector.collect():
            intake.offer("serial", encode(segment))
        return intake.take(version, ppo.samples_per_update, timeout=0.0)

    class Wiring(Hooks):
        def checkpointed(self, path: Path) -> None:  # learner -> evaluator
            announcement = decode(encode(CheckpointAnnouncement(learner.env_steps, learner.update_count, str(path),
                                                                time.time())), CheckpointAnnouncement)
            checkpoint = path.read_bytes()
            factories = [EnvFactory(env_id, run.env.settings)] * num_envs
            make_envs = functools.partial(gym.vector.SyncVectorEnv, factories, autoreset_mode=AutoresetMode.DISABLED)
            metrics, records = evaluate(load_policy(checkpoint, *spaces), make_envs, env_id, episodes, seed + 100_000)
            store.add(EvaluationResult(announcement.step, announcement.version, announcement.path, env_id, metrics,
                                       tuple(records), time.time()), checkpoint)

        def updated(self, segments: list[Segment], metrics: dict[str, float]) -> None:
            broadcast()
            print(f"version {learner.update_count}  env steps {learner.env_steps}  "
                  f"score {score_of(store.all()[-1]):.3f}  approx kl {metrics['approx_kl']:.4f}", file=sys.stderr)

    try:
        broadcast()
        Training(learner, Checkpoints(run_dir / "checkpoints"), run.total_steps).run(take, Wiring(), save_first=True)
    finally:
        envs.close()
    return store


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl serial", description=__doc__.split("\n\n")[0])
    add_options(parser, RunConfig, only=("env", "preset", "total_steps"))
    parser.add_argument("--run-dir", type=Path, default=Path("runs/serial"), help="checkpoints and results")
    parser.add_argument("--config", type=Path, help="TOML file of the run's settings (common/run_config.py; e.g. an "
                        "up run's run.toml): env_id, [env], preset, [policy], [ppo], total_steps; the rest is up's")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a run setting, e.g. ppo.samples_per_update=1024")
    parser.add_argument("--num-envs", type=int, default=2, help="envs stepped in this process (default 2)")
    parser.add_argument("--segment-length", type=int, default=64, help="steps per segment (default 64)")
    parser.add_argument("--episodes", type=int, default=4, help="evaluation episodes per checkpoint (default 4)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        run = RunConfig.load(args.config, [*given_overrides(args), *args.set, f"run_dir={str(args.run_dir)!r}"],
                             gpu=False)
    except ConfigError as error:
        print(f"planrl serial: {error}", file=sys.stderr)
        return 2
    store = run_serial(run, args.num_envs, args.segment_length, args.episodes, args.seed)
    best = store.best()
    print(format_table(store.all(), best.step if best else None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
