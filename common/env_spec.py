"""EnvSpec: which env a run drives and with which settings, as one typed value in every config that makes
envs (the run's, each service's, ``planrl train``'s).

Its plain form is the two keys a run.toml has always had, so files read as before::

    env_id = "PlanRL/Town-v0"
    [env]
    action_mode = "control"

A config holds it as a field flattened into its own table (``FLAT``, common/config.py): ``from_dict``
gathers ``env_id`` and ``env`` into the spec and ``to_dict`` writes them back. The settings of a PlanRL/...
env are checked as an ``EnvConfig`` when the spec is made, so a wrong key stops a run before any process
starts, and ``config`` hands them on typed; any other env's are its keyword arguments, unchecked.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, Any

from common.config import from_dict
from common.env_id import DEFAULT_ENV_ID
from common.presets import merged

if TYPE_CHECKING:
    from common.sim.env_config import EnvConfig

FLAT = {"flatten": True}
"""Field metadata of a config's EnvSpec field: its keys (env_id, env) sit in the config's own table."""


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """An env id and the env's settings."""

    id: str = dataclasses.field(default=DEFAULT_ENV_ID, metadata={"key": "env_id", "flag": "--env-id"})
    """gymnasium id of the env ("module:Namespace/Name-vN" also works)."""
    settings: dict[str, Any] = dataclasses.field(default_factory=dict, metadata={"key": "env", "flag": "--env"})
    """Env settings (EnvConfig fields for PlanRL/... envs, e.g. action_mode="control"; keyword arguments of
    any other env), as given: fields left out keep EnvConfig's defaults."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "settings", dict(self.settings))  # never shared with the caller's table
        self.config  # noqa: B018 - checked now, so a wrong setting is refused where the spec is made

    @property
    def planrl(self) -> bool:
        """Whether the env is one of PlanRL's, whose settings are EnvConfig's."""
        return self.id.startswith("PlanRL/")

    @functools.cached_property
    def config(self) -> EnvConfig | None:
        """The settings as an EnvConfig for a PlanRL/... env; None for any other env."""
        if not self.planrl:
            return None
        from common.sim.env_config import EnvConfig  # light: the simulator loads only with the env itself

        return from_dict(EnvConfig, self.settings, where="env")

    def with_settings(self, changes: dict[str, Any]) -> EnvSpec:
        """This env with ``changes`` laid over its settings, table by table (checked again)."""
        return EnvSpec(self.id, merged(self.settings, changes))
