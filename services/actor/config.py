"""An actor's settings (``planrl actor --config``), apart from its code: ``planrl up`` builds them without
importing the service."""

from __future__ import annotations

import dataclasses
import re
import socket
import zlib

from common.config import ConfigError
from common.env_spec import FLAT, EnvSpec
from common.policy import PolicyConfig
from common.wire import keys
from common.wire.session import WireConfig


@dataclasses.dataclass(frozen=True)
class ActorConfig:
    """One actor process (DESIGN.md §5)."""

    actor_id: str = ""
    """Unique per actor in a run; becomes a zenoh key chunk. Empty: this host's name (distinct per
    container when compose scales the actor service)."""
    env: EnvSpec = dataclasses.field(default_factory=EnvSpec, metadata=FLAT)
    """The env the actor steps (``env_id`` and ``[env]`` in its file; common/env_spec.py)."""
    num_envs: int = 2
    """Env processes of this actor."""
    egos_per_env: int = 0
    """Envs each env process steps: for PlanRL/Town-v0, egos sharing one SUMO town (``common.sim.multi_env``);
    the policy acts for num_envs × egos_per_env at once. 1: a town per ego; 0: 8 for an env with a vector
    entry point (PlanRL/Town-v0), 1 for others (``common.ppo.vector_env.egos_per_env``)."""
    segment_length: int = 128
    """Steps per published segment [env steps]."""
    seed: int | None = None
    """Seed of the envs; None: derived from actor_id, so actors of a run drive different episodes."""
    in_process: bool = False
    """Step the envs in this process instead of spawned ones (debugging, fast tests)."""
    max_segments: int = 0
    """Stop after publishing this many segments per env; 0: run until stopped."""
    torch_threads: int = 1
    """CPU threads for inference (batch inference of a few envs does not scale past one or two)."""
    steps_per_version: int = 0
    """Pause after this many env steps with one policy version until newer weights arrive (for at most
    version_wait_s); 0: never. Where actors and learner share the cores, experience beyond what the
    learner's next update takes is dropped anyway, and collecting it only slows the update (planrl up
    sets this)."""
    version_wait_s: float = 120.0
    """Longest pause for newer weights [s]: if another actor died, the learner may need more steps than the
    others would send, and waiting for ever would stall the run."""
    samples_per_update: int = 0
    """The learner's ppo.samples_per_update (planrl up sets it): where given, each version's share is it
    divided among the actors alive now (by liveliness), so when one dies or hangs the others collect its
    part instead of pausing for weights that wait on it; 0: the share is steps_per_version."""
    shares_ahead: int = 1
    """Shares collected with one version beyond its own before pausing: while the learner updates on one
    share, the next is collected with the weights the actor has (policy lag 1, within the learner's
    max_policy_lag), so neither the learner nor the envs wait for the other (Sample Factory's overlap).
    0: pause after the share until the update's weights arrive."""
    policy: PolicyConfig = PolicyConfig()
    wire: WireConfig = WireConfig()

    def __post_init__(self) -> None:
        if not self.actor_id:
            host = re.sub(r"[^A-Za-z0-9_.\-]", "-", socket.gethostname()) or "actor"
            object.__setattr__(self, "actor_id", host)
        try:
            keys.check_name("actor_id", self.actor_id)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        for name in ("num_envs", "segment_length", "torch_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("egos_per_env", "max_segments", "steps_per_version", "version_wait_s", "samples_per_update",
                     "shares_ahead"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must not be negative, got {getattr(self, name)}")

    @property
    def env_seed(self) -> int:
        return self.seed if self.seed is not None else zlib.crc32(self.actor_id.encode()) % 1_000_000
