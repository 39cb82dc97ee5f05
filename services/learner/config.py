"""The learner service's settings (``planrl learner --config``), apart from its code: ``planrl up`` builds
them without importing the service."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from common.config import ConfigError
from common.env_spec import FLAT, EnvSpec
from common.policy import PolicyConfig
from common.ppo.update import PpoConfig
from common.wire.session import WireConfig
from services.lifecycle import check_folder


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """The learner process (DESIGN.md §5)."""

    learner_id: str = "learner"
    env: EnvSpec = dataclasses.field(default_factory=EnvSpec, metadata=FLAT)
    """The actors' env (``env_id`` and ``[env]`` in its file); one instance is made at start to read the spaces."""
    total_steps: int = 10_000_000
    """Env-step budget: the learner stops after learning from this many (paper: 10M)."""
    max_policy_lag: int = 1
    """Segments acted by weights more than this many versions older than the current ones are dropped."""
    run_dir: str = "runs/default"
    """Checkpoints go to <run_dir>/checkpoints, metrics to <run_dir>/progress.csv and TensorBoard."""
    checkpoint_every: int = 1
    """Updates between checkpoints; 1: a crash loses at most the data accepted since the last update."""
    keep_checkpoints: int = 5
    """Newest checkpoints kept (the evaluator copies the best one aside)."""
    seed: int = 2021
    """Seed of the policy init and the minibatch shuffling (Roach: 2021)."""
    device: str = "auto"
    """"auto" (cuda when available), "cpu", "cuda", ..."""
    torch_threads: int = 0
    """CPU threads for the update; 0: torch's default."""
    resume: bool = True
    """Continue from the newest checkpoint in run_dir when there is one."""
    init_from: str = ""
    """A policy file a run with no checkpoint starts from (common/run_config.py RunConfig.init_from)."""
    max_checkpoint_failures: int = 3
    """Checkpoint writes failing in a row before the learner stops."""
    intake_max_mib: int = 1024
    """Rollout payloads held undecoded at most [MiB]; beyond it the oldest are dropped and counted."""
    intake_source_mib_per_s: float = 64.0
    """Rollout bytes one source may send per second (4x that as a burst) [MiB/s]; the excess is dropped."""
    segment_length: int = 128
    """The actors' segment_length [env steps] (planrl up sets it): a longer rollout is rejected, since it
    would count more env steps toward the budget than any actor collects at once."""
    max_abs_reward: float = 1000.0
    """Largest |reward| per step a rollout may hold (PlanRL's lie within [-32, 2]); values, log-probs and
    episode returns have bounds of their own (common/ppo/intake.py IntakeLimits)."""
    policy: PolicyConfig = PolicyConfig()
    ppo: PpoConfig = PpoConfig()
    preset: str = ""
    """Name of the preset these settings came from (common/presets.py; planrl up sets it), recorded in
    checkpoints with env's BEV settings so evaluation rebuilds the same observation."""
    run_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The whole run's settings (common/run_config.py; planrl up sets it), recorded in every checkpoint."""
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        for name in ("total_steps", "checkpoint_every", "keep_checkpoints", "max_checkpoint_failures",
                     "intake_max_mib", "intake_source_mib_per_s", "segment_length", "max_abs_reward"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.max_policy_lag < 0 or self.torch_threads < 0:
            raise ConfigError("max_policy_lag and torch_threads must not be negative")
        check_folder("run_dir", self.run_dir)

    @property
    def checkpoint_dir(self) -> Path:
        return Path(self.run_dir) / "checkpoints"
