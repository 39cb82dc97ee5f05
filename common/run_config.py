"""One training run's settings (``planrl up``): the env, the preset's network and PPO settings, how many
processes, the budget, the evaluation and the restarts, in one typed, frozen ``RunConfig``.

    config = RunConfig.load("run.toml", ["topology.actors=4", "ppo.epochs=2"])

``load`` lays the preset (common/presets.py) under the file and the overrides, so the config holds the
effective settings: the preset's whole PolicyConfig and PpoConfig with any changes on top, and the env
settings with the preset's BEV under the user's. ``planrl up`` writes it to ``<run_dir>/run.toml``, where
a resumed run reads it again, builds each service's own config from it, and the learner records it in
every checkpoint. A run.toml looks like this (every key is optional)::

    run = "try2"
    run_dir = "runs/try2"
    preset = "compact"
    total_steps = 2000000

    [env]
    action_mode = "control"

    [ppo]
    epochs = 4

    [topology]
    actors = 4

    [evaluation]
    every = 50000

    [actor]            # a service's own settings (see planrl actor --help)
    segment_length = 64
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from common.config import ConfigError, apply_overrides, differences, from_dict, read_file, to_dict
from common.env_id import DEFAULT_ENV_ID
from common.env_spec import FLAT, EnvSpec
from common.policy import SPEED_SETTINGS, PolicyConfig
from common.ppo.update import PpoConfig
from common.presets import PRESETS, default_preset, get_preset, merged
from common.wire import keys


SERVICES = ("learner", "actor", "evaluator")
"""The services with a settings table of their own in a run config."""

RUN_WIDE = ("env", "policy", "ppo")
"""Settings every service shares: given in a service's table (``--learner ppo.epochs=2``) they are the run's."""

FIXED = ("env_id", "env", "preset", "policy", "ppo")
"""Keys of a run.toml a resumed run cannot change: its checkpoints hold a network and an optimiser trained with them."""

HOW_NOT_WHAT = tuple(f"policy.{name}" for name in SPEED_SETTINGS)
"""Settings in FIXED that change how the network computes, not its weights: a resumed run may change them."""

RUN_WIDE_OF_A_LEARNER = ("env_id", "env", "preset", "total_steps", "init_from", "policy", "ppo")
"""The run's settings a learner's own config (the service's, planrl train's) has fields for."""


def flag(name: str, **metadata: Any) -> dict[str, Any]:
    """Field metadata naming the field's command-line option (common/cli_options.py)."""
    return {"flag": name, **metadata}


@dataclasses.dataclass(frozen=True)
class Topology:
    """The processes of a run on one machine."""

    actors: int = dataclasses.field(default=1, metadata=flag("--actors"))
    """Actor processes (on 2 cores one actor already outruns the learner; add actors with cores)."""
    envs_per_actor: int = dataclasses.field(default=2, metadata=flag("--envs-per-actor"))
    """Env processes per actor."""
    egos_per_env: int = dataclasses.field(default=0, metadata=flag("--egos-per-env"))
    """Egos sharing one town in each env process (envs per process for other envs); 1: a town per ego;
    0: 8 for PlanRL/Town-v0 (measured, ``common.ppo.vector_env.DEFAULT_EGOS_PER_ENV``), 1 for other envs."""
    port: int = dataclasses.field(default=7447, metadata=flag("--port"))
    """Loopback port of the zenoh router."""
    in_process_envs: bool = dataclasses.field(default=False, metadata=flag("--in-process-envs"))
    """Step each actor's and the evaluator's envs inside their process (faster start; for tests)."""

    def __post_init__(self) -> None:
        for name in ("actors", "envs_per_actor"):
            if getattr(self, name) < 1:
                raise ConfigError(f"topology.{name} must be at least 1, got {getattr(self, name)}")
        if self.egos_per_env < 0:
            raise ConfigError(f"topology.egos_per_env must not be negative, got {self.egos_per_env}")
        if not 0 < self.port < 65536:
            raise ConfigError(f"topology.port must be a TCP port, got {self.port}")


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """How the evaluator scores the run's checkpoints."""

    suite: str = dataclasses.field(default="procedural_eval", metadata=flag("--suite"))
    """Route suite of a PlanRL/... env's evaluator (common.sim.suites): the 24 routes of varied difficulty of
    "procedural_eval" by default; three scored routes say little about which checkpoint is best."""
    episodes: int = dataclasses.field(default=4, metadata=flag("--episodes"))
    """Episodes per checkpoint (envs without route suites)."""
    every: int = dataclasses.field(default=100_000, metadata=flag("--eval-every"))
    """Env steps between scored checkpoints; behind the learner the evaluator scores the newest first, then
    fills gaps (0: every checkpoint). On 2 cores one procedural_eval score takes minutes."""
    sampled: bool = dataclasses.field(default=True, metadata=flag("--no-sampled"))
    """Score each checkpoint by sampled actions too, beside the distributions' mode that picks the best."""
    wait_s: float = dataclasses.field(default=300.0, metadata=flag("--eval-wait"))
    """After the budget is spent, how long to wait for the evaluator to finish [s]."""
    helpers: int = dataclasses.field(default=0, metadata=flag("--eval-helpers"))
    """Helper evaluators beside the evaluator: they drive routes of the checkpoint it scores, so one
    checkpoint is scored by all of them at once (route suites; worth it where cores are free)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"evaluation.episodes must be at least 1, got {self.episodes}")
        if self.helpers < 0:
            raise ConfigError(f"evaluation.helpers must not be negative, got {self.helpers}")
        if self.every < 0 or self.wait_s < 0:
            raise ConfigError("evaluation.every and evaluation.wait_s must not be negative")


@dataclasses.dataclass(frozen=True)
class Restarts:
    """How often a crashed service is started again."""

    max_restarts: int = dataclasses.field(default=5, metadata=flag("--max-restarts"))
    """Restarts of one crashed service allowed within window_s; one more crash stops the run."""
    window_s: float = dataclasses.field(default=600.0, metadata=flag("--restart-window"))
    """Window of max_restarts [s]."""
    heartbeat_timeout_s: float = dataclasses.field(default=30.0, metadata=flag("--heartbeat-timeout"))
    """A service that sent heartbeats and then none for this long is taken as hung (stopped, deadlocked):
    it is said on the terminal and in its log, killed and restarted like a crashed one [s]; 0: never."""

    def __post_init__(self) -> None:
        if self.max_restarts < 0 or self.window_s <= 0:
            raise ConfigError("restarts.max_restarts must not be negative and restarts.window_s must be positive")
        if self.heartbeat_timeout_s < 0:
            raise ConfigError(f"restarts.heartbeat_timeout_s must not be negative, got {self.heartbeat_timeout_s}")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A whole training run. Build it with ``load``: the constructor takes settings as they are, without
    laying the preset under them."""

    run: str = dataclasses.field(default="default", metadata=flag("--run"))
    """Run name (zenoh keys planrl/<run>/...)."""
    run_dir: str = dataclasses.field(default="runs/up", metadata=flag("--run-dir"))
    """Checkpoints, evaluation results, progress.csv, TensorBoard files, service logs and run.toml."""
    env: EnvSpec = dataclasses.field(default_factory=EnvSpec, metadata=FLAT)
    """The env of every service (``env_id`` and ``[env]`` in the file): actors act in it, the learner records
    it in each checkpoint, the evaluator scores in it (in evaluation mode, for PlanRL/... envs)."""
    preset: str = dataclasses.field(default="auto", metadata=flag("--preset"))
    """Preset of common/presets.py (env BEV, network, PPO): "compact" (96 px, for a CPU), "paper" (192 px,
    Roach's CNN and schedule), "small" (earlier CPU preset); "auto": paper where a GPU is, else compact."""
    total_steps: int = dataclasses.field(default=10_000_000, metadata=flag("--steps"))
    """Env-step budget of the learner (paper: 10M)."""
    init_from: str = dataclasses.field(default="", metadata=flag("--init-from"))
    """A policy file (a checkpoint, an evaluator's best.pt, or planrl export's file) the run starts from
    instead of fresh weights, its env steps counted toward the budget; a run that has checkpoints of its
    own resumes from them instead. The file's network and BEV must be the run's."""
    policy: PolicyConfig = dataclasses.field(default=PolicyConfig(), metadata=flag(""))
    """The network (the preset's, with any changes: policy.KEY=VALUE)."""
    ppo: PpoConfig = dataclasses.field(default=PpoConfig(), metadata=flag(""))
    """The PPO schedule (the preset's, with any changes: ppo.KEY=VALUE)."""
    topology: Topology = Topology()
    evaluation: Evaluation = Evaluation()
    restarts: Restarts = Restarts()
    learner: dict[str, Any] = dataclasses.field(default_factory=dict, metadata=flag("--learner", example="max_policy_lag=2"))
    """Settings of the learner (see planrl learner --help)."""
    actor: dict[str, Any] = dataclasses.field(default_factory=dict, metadata=flag("--actor", example="segment_length=64"))
    """Settings of every actor (see planrl actor --help)."""
    evaluator: dict[str, Any] = dataclasses.field(default_factory=dict, metadata=flag("--evaluator", example="num_envs=4"))
    """Settings of the evaluator (see planrl evaluator --help)."""

    def __post_init__(self) -> None:
        if self.preset != "auto":
            get_preset(self.preset)
        if self.total_steps < 1:
            raise ConfigError(f"total_steps must be at least 1, got {self.total_steps}")
        try:
            keys.check_name("run name", self.run)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        for service in SERVICES:
            owned = sorted(set(getattr(self, service)) & {"preset", *RUN_WIDE})
            if owned:
                raise ConfigError(f"{service}.{owned[0]}: a setting of the whole run; set it as {owned[0]} instead")

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.topology.port}"

    @classmethod
    def load(cls, path: str | Path | None = None, overrides: Sequence[str] = (), *,
             under: Mapping[str, Any] | None = None, gpu: bool | None = None) -> RunConfig:
        """The file's settings (``under``'s beneath them, e.g. a resumed run's run.toml), then the overrides,
        over the preset's, checked once; ConfigError names the first wrong key. ``gpu``: whether the learner
        has one, for preset "auto" (None: whether this machine has one)."""
        data = merged(_hoisted(under or {}), _hoisted(read_file(path) if path is not None else {}))
        return cls.from_data(apply_overrides(data, [_hoisted_override(o) for o in overrides]), gpu=gpu)

    @classmethod
    def from_data(cls, data: Mapping[str, Any], gpu: bool | None = None) -> RunConfig:
        data = _hoisted(data)
        preset = data.get("preset", "auto")
        if preset == "auto":
            if gpu is None:
                import torch

                gpu = torch.cuda.is_available()
            preset = default_preset(gpu)
        if not isinstance(preset, str) or preset not in PRESETS:
            raise ConfigError(f"preset: unknown preset {preset!r}; one of {', '.join(PRESETS)}")
        chosen = get_preset(preset)
        env_id = data.get("env_id", DEFAULT_ENV_ID)
        base = {"policy": to_dict(chosen.policy), "ppo": to_dict(chosen.ppo),
                "env": chosen.env_settings(env_id if isinstance(env_id, str) else "")}
        return from_dict(cls, merged(base, {**data, "preset": preset}))

    def changed_from(self, saved: RunConfig) -> list[str]:
        """The FIXED settings in which this config differs from ``saved``, as ``key: saved -> now`` lines."""
        lines, old_table, new_table = [], to_dict(saved), to_dict(self)
        for name in FIXED:
            for key, (old, new) in differences(old_table.get(name), new_table.get(name), name):
                if key not in HOW_NOT_WHAT:
                    lines.append(f"{key}: {old!r} -> {new!r}")
        return lines


def recorded_settings(config: Any) -> dict[str, Any]:
    """What a learner's checkpoints record as the run's settings (common.ppo.checkpoint.RUN_SETTINGS): the
    RunConfig its config came from (``config.run_config``, as planrl up and planrl train set it), else, for
    a learner started on its own, its config's RUN_WIDE_OF_A_LEARNER settings, in a RunConfig's form."""
    if config.run_config:
        return dict(config.run_config)
    return {key: value for key, value in to_dict(config).items() if key in RUN_WIDE_OF_A_LEARNER}


def _hoisted(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with the RUN_WIDE tables of its service tables laid over the run's own."""
    data = dict(data)
    for service in SERVICES:
        if isinstance(data.get(service), Mapping):
            own = dict(data[service])
            data = merged(data, {key: own.pop(key) for key in RUN_WIDE if isinstance(own.get(key), Mapping)})
            data[service] = own
    return data


def _hoisted_override(override: str) -> str:
    """``learner.ppo.epochs=2`` as ``ppo.epochs=2``; any other override as it is (kept in its place in the
    order, so a later ``--set ppo.epochs=3`` still wins)."""
    key, sep, value = override.partition("=")
    parts = key.strip().split(".")
    if sep and len(parts) > 2 and parts[0] in SERVICES and parts[1] in RUN_WIDE:
        return f"{'.'.join(parts[1:])}={value}"
    return override
