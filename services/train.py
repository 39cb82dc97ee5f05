"""``planrl train --local``: env processes and the PPO learner in one command, on one machine.

    planrl train --local --run-dir runs/try1 --steps 200000
    planrl train --local --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 20000 --set ppo.learning_rate=3e-4

N env processes (gymnasium AsyncVectorEnv, started with "spawn") step with the current weights; every
``ppo.samples_per_update`` steps the learner runs one PPO update in this process. A progress bar shows
env steps, steps/s, the mean return of recent episodes and the time left. Metrics go to
``<run-dir>/progress.csv`` and TensorBoard (``<run-dir>/tensorboard``), checkpoints to
``<run-dir>/checkpoints``; by default a run resumes from its newest checkpoint. The env processes are
restarted on resume, so episodes in flight at the checkpoint are not continued (their envs are reset
with fresh seeds); weights, optimiser, schedule, counters and RNGs continue exactly.

The quick way to try an idea; the distributed services (actor, learner, evaluator over zenoh) reuse the
same library parts: common.ppo.rollout, batch, update and checkpoint.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import math
import random
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from common.config import ConfigError, apply_overrides, from_dict, read_file, to_dict
from common.policy import Policy, PolicyConfig
from common.ppo.batch import batch_from_segments, episode_statistics
from common.ppo.checkpoint import checkpoint_path, latest_checkpoint, list_checkpoints, load_checkpoint, save_checkpoint
from common.ppo.rollout import RolloutCollector
from common.ppo.training_log import CSV_NAME, TrainingLog
from common.ppo.update import Learner, PpoConfig, resolve_device
from common.presets import PRESETS, default_preset, get_preset, merged
from common.ppo.vector_env import make_vector_env

DEFAULT_ENV_ID = "PlanRL/Town-v0"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One local training run: the env, the budget and the parts' own settings."""

    env_id: str = DEFAULT_ENV_ID
    """gymnasium id of the env ("module:Namespace/Name-vN" also works)."""
    env: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Keyword arguments for the env (e.g. EnvConfig fields of PlanRL/Town-v0)."""
    num_envs: int = 6
    """Env processes (Roach: 6, one per town)."""
    total_steps: int = 10_000_000
    """Env-step budget of the run (paper: 10M)."""
    seed: int = 2021
    """Seed of the policy init, the shuffling and the envs (Roach: 2021)."""
    device: str = "auto"
    """Learner device: "auto" (cuda when available, else cpu), "cpu", "cuda", "cuda:1", ..."""
    checkpoint_every: int = 10
    """Updates between checkpoints (one is always written at the end)."""
    keep_checkpoints: int = 5
    """Newest checkpoints kept on disk."""
    policy: PolicyConfig = PolicyConfig()
    ppo: PpoConfig = PpoConfig()
    preset: str = "paper"
    """Name of the preset the settings started from (common/presets.py), recorded in checkpoints."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "total_steps", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")

    @property
    def segment_length(self) -> int:
        """Steps per env per update, so that one update sees at least ppo.samples_per_update samples."""
        return math.ceil(self.ppo.samples_per_update / self.num_envs)


def build_config(preset: str, path: Path | None, overrides: list[str], device: str | None) -> TrainConfig:
    """The preset's env, policy and PPO settings, then the TOML file, then ``--set`` overrides, checked once.
    "auto": paper on a GPU, compact otherwise."""
    if preset == "auto":
        preset = default_preset(resolve_device(device or "auto").type == "cuda")
    chosen = get_preset(preset)
    data: dict[str, Any] = {"preset": preset, "ppo": to_dict(chosen.ppo), "policy": to_dict(chosen.policy)}
    if path is not None:
        loaded = read_file(path)
        for section in ("ppo", "policy"):
            data[section].update(loaded.pop(section, {}))
        data.update(loaded)
    if device is not None:
        data["device"] = device
    data = apply_overrides(data, overrides)
    env_id = data.get("env_id", DEFAULT_ENV_ID)
    data["env"] = merged(chosen.env_settings(env_id if isinstance(env_id, str) else ""), data.get("env", {}))
    return from_dict(TrainConfig, data)


def train(config: TrainConfig, run_dir: Path, resume: bool = True, progress: bool = True, in_process: bool = False) -> int:
    """Run until ``config.total_steps`` env steps have been learned from; returns the exit status."""
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)
    try:
        envs = make_vector_env(config.env_id, config.num_envs, config.env, asynchronous=not in_process)
    except ValueError as error:
        print(f"planrl train: {error}", file=sys.stderr)
        return 2
    try:
        policy = Policy.build(config.policy, envs.single_observation_space, envs.single_action_space)
        learner = Learner(policy, config.ppo, config.device, seed=config.seed)
        checkpoints = run_dir / "checkpoints"
        if not resume:
            for old in list_checkpoints(checkpoints):
                old.unlink()
            (run_dir / CSV_NAME).unlink(missing_ok=True)
        last = latest_checkpoint(checkpoints)
        if last is not None:
            try:
                load_checkpoint(last, learner)
            except ValueError as error:
                print(f"planrl train: cannot resume from {last}: {error}; or start over with --fresh", file=sys.stderr)
                return 2
            print(f"resumed from {last} at {learner.env_steps} env steps", file=sys.stderr)
        # Fresh env seeds per resume point, so a resumed run does not replay the episodes it already saw.
        collector = RolloutCollector(
            envs, policy, config.segment_length, seed=config.seed + learner.update_count * config.num_envs
        )
        recent_returns: collections.deque[float] = collections.deque(maxlen=100)
        extra = {"train_config": to_dict(config)}
        recorded = {"preset": config.preset, "env": config.env}
        bar = tqdm(total=config.total_steps, initial=learner.env_steps, unit="step", disable=not progress, dynamic_ncols=True)
        with TrainingLog(run_dir) as log, bar:
            try:
                while learner.env_steps < config.total_steps:
                    collector.policy_version = learner.update_count
                    started = time.perf_counter()
                    segments = collector.collect()
                    collect_seconds = time.perf_counter() - started
                    batch = batch_from_segments(segments, config.ppo)
                    metrics = learner.update(batch)
                    stats = episode_statistics(segments)
                    stats.update({f"episode_{key}": value for key, value in collector.pop_episode_info().items()})
                    for segment in segments:
                        recent_returns.extend(segment.episode_returns.tolist())
                    samples = len(batch.log_probs)
                    metrics.update(stats, collect_seconds=collect_seconds, collect_steps_per_second=samples / collect_seconds)
                    log.write(learner.env_steps, metrics)
                    if recent_returns:
                        bar.set_postfix(ret=f"{np.mean(recent_returns):.2f}", upd=learner.update_count, refresh=False)
                    bar.update(samples)
                    if learner.update_count % config.checkpoint_every == 0:
                        save_checkpoint(checkpoints, learner, extra, keep=config.keep_checkpoints, **recorded)
            except KeyboardInterrupt:
                path = save_checkpoint(checkpoints, learner, extra, keep=config.keep_checkpoints, **recorded)
                print(f"\ninterrupted; saved {path}", file=sys.stderr)
                return 130
            if latest_checkpoint(checkpoints) != checkpoint_path(checkpoints, learner.update_count):
                save_checkpoint(checkpoints, learner, extra, keep=config.keep_checkpoints, **recorded)
    finally:
        envs.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--local", action="store_true", help="run env processes and the learner here, in one command")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/local"), help="where checkpoints, progress.csv and TensorBoard files go")
    parser.add_argument("--env-id", help=f"gymnasium env id (default {DEFAULT_ENV_ID})")
    parser.add_argument("--num-envs", type=int, help="env processes (default 6)")
    parser.add_argument("--steps", type=int, help="env-step budget of the run (default 10M, the paper's)")
    parser.add_argument("--seed", type=int, help="seed of init, shuffling and envs (default 2021)")
    parser.add_argument("--device", help='learner device: "auto" (default: cuda if available), "cpu", "cuda"')
    parser.add_argument(
        "--preset",
        choices=("auto", *PRESETS),
        default="auto",
        help='settings to start from (common/presets.py): "paper" (192 px BEV, Roach\'s CNN, 12288 samples, 20 '
        'epochs), "compact" (96 px BEV, compact CNN, a 2-core PPO schedule), "small" (earlier CPU preset), '
        '"auto" (default: paper on a GPU, compact otherwise)',
    )
    parser.add_argument("--config", type=Path, help="TOML file with TrainConfig fields and [ppo], [policy], [env] tables")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting, e.g. ppo.epochs=10")
    parser.add_argument("--fresh", action="store_true", help="start over: delete the checkpoints and progress.csv already in --run-dir")
    parser.add_argument("--in-process", action="store_true", help="step the envs in this process (debugging)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if not args.local:
        parser.print_usage(sys.stderr)
        print("planrl train: only --local is implemented here; distributed training runs as services", file=sys.stderr)
        return 2
    overrides = list(args.set)
    for flag, key in (("env_id", "env_id"), ("num_envs", "num_envs"), ("steps", "total_steps"), ("seed", "seed")):
        value = getattr(args, flag)
        if value is not None:
            overrides.append(f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    try:
        config = build_config(args.preset, args.config, overrides, args.device)
    except ConfigError as error:
        print(f"planrl train: {error}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop_as_interrupt)
    return train(config, args.run_dir, resume=not args.fresh, progress=not args.no_progress, in_process=args.in_process)


def _stop_as_interrupt(signum: int, frame: Any) -> None:
    """SIGTERM (a scheduler, ``kill``) stops a run as Ctrl-C does: it saves a checkpoint first."""
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
