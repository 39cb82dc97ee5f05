"""The evaluator's settings (``planrl evaluator --config``), apart from its code: ``planrl up`` builds them
without importing the service."""

from __future__ import annotations

import dataclasses
import os
import re
import socket
from pathlib import Path

from common.config import ConfigError
from common.env_spec import FLAT, EnvSpec
from common.wire import keys
from common.wire.session import WireConfig
from services.lifecycle import check_folder


@dataclasses.dataclass(frozen=True)
class EvaluatorConfig:
    """The evaluator process (DESIGN.md §5)."""

    evaluator_id: str = "evaluator"
    """This evaluator's name in the run; a helper left at the default takes helper-<host>-<pid>."""
    env: EnvSpec = dataclasses.field(default_factory=EnvSpec, metadata=FLAT)
    """The evaluation env (``env_id`` and ``[env]`` in its file: evaluation mode, route suite, ...)."""
    suite: str = ""
    """Name recorded with the results; empty: the env id."""
    episodes: int = 10
    """Episodes per checkpoint; with a route suite (env mode "eval"), every route of the suite instead."""
    num_envs: int = 2
    """Evaluation envs stepping in parallel."""
    eval_every: int = 0
    """Env steps between scored checkpoints. Behind the learner, the evaluator scores the newest checkpoint
    first, then fills the widest gaps; one closer than this to a scored checkpoint is skipped. 0: every
    checkpoint, newest first."""
    total_steps: int = 0
    """The learner's env-step budget (planrl up sets it): the checkpoint that reaches it, the run's last,
    is scored even when it lies within ``eval_every`` of a scored one. 0: not known."""
    sampled: bool = False
    """Also score each checkpoint by sampled actions (metrics ``sampled/<name>``), beside the mode's
    score that "best" is judged by: early in training the mode can stand still where samples drive."""
    repetitions: int = 1
    """Route suites: drive each route this many times per checkpoint, each with other traffic seeds; the
    metrics are means over repetitions, ``<name>/std`` their spread. Each repetition costs a whole suite:
    raise ``eval_every`` (or add helpers) so scoring keeps up with the learner."""
    seed: int = 100_000
    """Episode k of every checkpoint is seeded seed + k (apart from the training seeds)."""
    in_process: bool = False
    """Step the envs in this process (debugging, fast tests)."""
    results_dir: str = "runs/default/evaluation"
    """results.jsonl and best.pt go here."""
    checkpoint_dir: str = ""
    """The learner's checkpoint folder, the only one checkpoints are read from; empty: the folder
    ``checkpoints`` beside results_dir (<run_dir>/checkpoints, as the learner writes it)."""
    step_budget: int = 10_000_000
    """Only checkpoints within this many env steps compete for best (paper: 10M)."""
    rescan_seconds: float = 10.0
    """How often to ask the learner for the checkpoints it keeps [s]."""
    torch_threads: int = 1
    niceness: int = 0
    """Added to this process's nice value at start (0-19; its env processes inherit it): where training and
    scoring share too few cores, a niced evaluator takes only the time training leaves (planrl up sets 10
    on a machine of fewer than 8 cores)."""
    role: str = "lead"
    """"lead": schedules, scores and stores (one per run). "helper": drives routes of the lead's current
    checkpoint, claimed over zenoh, with its own env processes; it stores nothing (a route suite only)."""
    claim_timeout_s: float = 1800.0
    """A helper's claimed route not back after this long is driven again by whoever asks next [s]."""
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        if self.role not in ("lead", "helper"):
            raise ConfigError(f'role must be "lead" or "helper", got {self.role!r}')
        if self.role == "helper" and self.evaluator_id == "evaluator":  # helpers of a run need their own names
            host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname()) or "host"
            object.__setattr__(self, "evaluator_id", f"helper-{host}-{os.getpid()}")
        try:
            keys.check_name("evaluator_id", self.evaluator_id)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        env = self.env.config
        if self.role == "helper" and (env is None or env.mode != "eval" or not env.suite or self.in_process):
            raise ConfigError('a helper drives route suites in env processes: set env.mode="eval", env.suite '
                              "and in_process=false")
        if self.claim_timeout_s <= 0:
            raise ConfigError(f"claim_timeout_s must be positive, got {self.claim_timeout_s}")
        if not 0 <= self.niceness <= 19:
            raise ConfigError(f"niceness must be within 0-19, got {self.niceness}")
        for name in ("episodes", "num_envs", "step_budget", "torch_threads", "repetitions"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.eval_every < 0:
            raise ConfigError(f"eval_every must be 0 or more env steps, got {self.eval_every}")
        if self.total_steps < 0:
            raise ConfigError(f"total_steps must be 0 or more env steps, got {self.total_steps}")
        if self.rescan_seconds <= 0:
            raise ConfigError(f"rescan_seconds must be positive, got {self.rescan_seconds}")
        check_folder("results_dir", self.results_dir)

    @property
    def checkpoint_folder(self) -> Path:
        return Path(self.checkpoint_dir) if self.checkpoint_dir else Path(self.results_dir).parent / "checkpoints"
