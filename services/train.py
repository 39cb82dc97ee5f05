"""``planrl train --local``: env processes and the PPO learner in one command, on one machine.

    planrl train --local --run-dir runs/try1 --steps 200000
    planrl train --local --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 20000 --set ppo.learning_rate=3e-4
    planrl train --local --config runs/up/run.toml --run-dir runs/local2   # the settings of a planrl up run

Its settings are a RunConfig (common/run_config.py, the file ``planrl up`` reads and writes as run.toml;
its env, preset, network, PPO and budget are used here, its processes and evaluation are up's) and train's
own (``num_envs``, ``seed``, ``device``, ``checkpoint_every``, ``keep_checkpoints``).

N env processes (gymnasium AsyncVectorEnv, started with "spawn") step with the current weights; every
``ppo.samples_per_update`` steps the learner runs one PPO update in this process. A progress bar shows
env steps, steps/s, the mean return of recent episodes and the time left. Metrics go to
``<run-dir>/progress.csv`` and TensorBoard (``<run-dir>/tensorboard``), checkpoints to
``<run-dir>/checkpoints``; by default a run resumes from its newest checkpoint. The env processes are
restarted on resume, so episodes in flight at the checkpoint are not continued (their envs are reset
with fresh seeds); weights, optimiser, schedule, counters and RNGs continue exactly.

The quick way to try an idea; the loop is common.ppo.training's, the same the learner service and
``planrl serial`` run, with a local RolloutCollector as the source of experience.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from common.config import ConfigError, apply_overrides, from_dict, to_dict
from common.policy import Policy, PolicyConfig
from common.ppo.checkpoint import RUN_SETTINGS
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import Segment
from common.ppo.training import (Checkpoints, Hooks, LocalCollection, ResumeError, Stop, Training, env_seed,
                                 seed_everything)
from common.ppo.training_log import CSV_NAME, TrainingLog
from common.ppo.update import Learner, PpoConfig, resolve_device
from common.cli_options import add_options, given_overrides
from common.env_spec import FLAT, EnvSpec
from common.run_config import RunConfig, flag, recorded_settings
from common.ppo.vector_env import make_vector_env
from common.stop import StopSignal



@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One local training run: the env, the budget and the parts' own settings."""

    env: EnvSpec = dataclasses.field(default_factory=EnvSpec, metadata=FLAT)
    """The env (``env_id`` and ``[env]`` in a file; common/env_spec.py)."""
    num_envs: int = dataclasses.field(default=6, metadata=flag("--num-envs"))
    """Env processes (Roach: 6, one per town)."""
    total_steps: int = 10_000_000
    """Env-step budget of the run (paper: 10M)."""
    init_from: str = ""
    """A policy file a run with no checkpoint starts from (common/run_config.py RunConfig.init_from)."""
    seed: int = dataclasses.field(default=2021, metadata=flag("--seed"))
    """Seed of the policy init, the shuffling and the envs (Roach: 2021)."""
    device: str = dataclasses.field(default="auto", metadata=flag("--device"))
    """Learner device: "auto" (cuda when available, else cpu), "cpu", "cuda", "cuda:1", ..."""
    checkpoint_every: int = 10
    """Updates between checkpoints (one is always written at the end)."""
    keep_checkpoints: int = 5
    """Newest checkpoints kept on disk."""
    policy: PolicyConfig = PolicyConfig()
    ppo: PpoConfig = PpoConfig()
    preset: str = "paper"
    """Name of the preset the settings started from (common/presets.py), recorded in checkpoints."""
    run_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The RunConfig these settings came from, recorded in checkpoints as planrl up's learner records it."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "total_steps", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")

    @property
    def segment_length(self) -> int:
        """Steps per env per update, so that one update sees at least ppo.samples_per_update samples."""
        return math.ceil(self.ppo.samples_per_update / self.num_envs)


OWN = ("num_envs", "seed", "device", "checkpoint_every", "keep_checkpoints")
"""TrainConfig's own settings; every other one is the RunConfig's (common/run_config.py), the file ``planrl up``
reads and writes, whose topology, evaluation, restarts and service tables only up uses."""


def build_config(preset: str | None, path: Path | None, overrides: list[str], device: str | None) -> TrainConfig:
    """The run's settings (a RunConfig file, e.g. an up run's run.toml, then the overrides, over the preset's)
    and train's own (OWN: ``--set num_envs=3``), checked once. ``preset`` and ``device`` (None: the file's,
    or the overrides') go under the overrides; preset "auto": paper where the device is a GPU, else compact."""
    overrides = [*([f"preset={preset!r}"] if preset else []), *([f"device={device!r}"] if device else []), *overrides]
    own = [override for override in overrides if override.partition("=")[0].strip() in OWN]
    shared = [override for override in overrides if override not in own]
    data = apply_overrides({}, own)
    try:
        gpu = resolve_device(data.get("device", "auto")).type == "cuda"
    except (RuntimeError, TypeError) as error:
        raise ConfigError(f"device: {error}") from None
    run = RunConfig.load(path, shared, gpu=gpu)
    return from_dict(TrainConfig, {**data, "env": run.env, "total_steps": run.total_steps, "init_from": run.init_from,
                                   "policy": run.policy, "ppo": run.ppo, "preset": run.preset,
                                   "run_config": to_dict(run)})


def train(config: TrainConfig, run_dir: Path, resume: bool = True, progress: bool = True, in_process: bool = False,
          stop: Stop | None = None) -> int:
    """Run until ``config.total_steps`` env steps have been learned from, or ``stop``; returns the exit status."""
    seed_everything(config.seed)
    try:
        envs = make_vector_env(config.env.id, config.num_envs, config.env.settings, asynchronous=not in_process)
    except ValueError as error:
        print(f"planrl train: {error}", file=sys.stderr)
        return 2
    try:
        policy = Policy.build(config.policy, envs.single_observation_space, envs.single_action_space)
        learner = Learner(policy, config.ppo, config.device, seed=config.seed)
        checkpoints = Checkpoints(run_dir / "checkpoints", config.checkpoint_every, config.keep_checkpoints,
                                  {RUN_SETTINGS: recorded_settings(config)}, config.preset, config.env.settings)
        if not resume:
            checkpoints.clear()
            (run_dir / CSV_NAME).unlink(missing_ok=True)
        training = Training(learner, checkpoints, config.total_steps)
        try:
            resumed = training.resume()
        except ResumeError as error:
            print(f"planrl train: {error}; or start over with --fresh", file=sys.stderr)
            return 2
        if resumed is not None:
            print(f"resumed from {resumed} at {learner.env_steps} env steps", file=sys.stderr)
        elif config.init_from:
            try:
                training.start_from(config.init_from)
            except ValueError as error:
                print(f"planrl train: cannot start from {error}", file=sys.stderr)
                return 2
            print(f"started from {config.init_from} at {learner.env_steps} env steps", file=sys.stderr)
        collector = RolloutCollector(envs, policy, config.segment_length,
                                     seed=env_seed(config.seed, learner.update_count, config.num_envs))
        bar = tqdm(total=config.total_steps, initial=learner.env_steps, unit="step", disable=not progress, dynamic_ncols=True)
        with TrainingLog(run_dir) as log, bar:
            stopped = training.run(LocalCollection(collector), _Progress(training, log, bar), stop)
        if stopped:
            print(f"\ninterrupted; saved {checkpoints.newest()}", file=sys.stderr)
            return 130
    finally:
        # A stop can land inside a vector step with its replies half read; closing would then wait for the
        # rest for ever (seen: Ctrl-C of a 6-env run hung in close). Past 5 s the env processes are ended.
        envs.close(timeout=5)
    return 0


class _Progress(Hooks):
    """Each update's metrics to progress.csv and TensorBoard, and the progress bar moved on."""

    def __init__(self, training: Training, log: TrainingLog, bar: tqdm) -> None:
        self.training, self.log, self.bar = training, log, bar

    def updated(self, segments: list[Segment], metrics: dict[str, float]) -> None:
        learner = self.training.learner
        self.log.write(learner.env_steps, metrics)
        if self.training.mean_return is not None:
            self.bar.set_postfix({"ret": f"{self.training.mean_return:.2f}",
                                  "r/step": f"{self.training.reward_per_step or 0.0:.3f}", "upd": learner.update_count},
                                 refresh=False)
        self.bar.update(sum(segment.length for segment in segments))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--local", action="store_true", help="run env processes and the learner here, in one command")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/local"), help="where checkpoints, progress.csv and TensorBoard files go")
    add_options(parser, RunConfig, only=("env", "preset", "total_steps", "init_from"))
    add_options(parser, TrainConfig, only=OWN)
    parser.add_argument("--config", type=Path, help="TOML file of the run's settings, as planrl up reads (common/run_config.py; "
                        "e.g. an up run's run.toml): env_id, [env], preset, [policy], [ppo], total_steps; the rest is up's")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a setting, e.g. ppo.epochs=10, or one of train's own: {', '.join(OWN)}")
    parser.add_argument("--fresh", action="store_true", help="start over: delete the checkpoints and progress.csv already in --run-dir")
    parser.add_argument("--in-process", action="store_true", help="step the envs in this process (debugging)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if not args.local:
        parser.print_usage(sys.stderr)
        print("planrl train: only --local is implemented here; distributed training runs as services", file=sys.stderr)
        return 2
    try:
        config = build_config(None, args.config, [*given_overrides(args), *args.set], None)
    except ConfigError as error:
        print(f"planrl train: {error}", file=sys.stderr)
        return 2
    # SIGTERM (a scheduler, ``kill``) stops a run as Ctrl-C does: the update under way is dropped, a
    # checkpoint of the last finished one saved, and the exit status is 130.
    try:
        return train(config, args.run_dir, resume=not args.fresh, progress=not args.no_progress,
                     in_process=args.in_process, stop=StopSignal())
    except KeyboardInterrupt:  # a second Ctrl-C: out at once, the newest checkpoint on disk is what is kept
        print("\ninterrupted again; stopped without a last checkpoint", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
