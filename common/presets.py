"""Presets: the env, network and PPO settings that go together, picked by one name.

``paper`` reproduces the paper: the 192 px BEV at 5 px/m, Roach's CNN, Roach's PPO schedule (12288
samples per update, 20 epochs, lr 1e-5). It is the default where the learner has a GPU.

``compact`` is the same method on a smaller picture, the default without a GPU (``make train``,
``planrl up``, ``planrl train --local``): the same 15 channels drawn directly at 96 px and 2.5 px/m
(``common.sim.bev.COMPACT_BEV``: the same 38.4 m field, the ego 8 m above the bottom edge, the 3.2 m
route line, walkers at twice their size), an encoder sized for it (``common.policy.compact_cnn``), and
the paper's Beta heads, reward, exploration priors and planner unchanged. Its PPO schedule
(``common.ppo.update.PRESETS["compact"]``, reasons there) is tuned for a 2-core machine.

``small`` is the PPO-only preset of earlier versions (paper picture and network, 2048 samples, 4 epochs,
lr 5e-5); it stays so that runs started with it resume and its checkpoints evaluate.

Every checkpoint records its preset and the env settings that shape the observation
(``common.ppo.checkpoint``), so evaluation and rendering rebuild the env and the network it was
trained with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from common.config import ConfigError, to_dict
from common.policy import PolicyConfig
from common.ppo.update import PRESETS as PPO_PRESETS
from common.ppo.update import PpoConfig
from common.sim.bev import COMPACT_BEV, BevConfig


@dataclasses.dataclass(frozen=True)
class Preset:
    name: str
    bev: BevConfig
    """The BEV of PlanRL envs (other envs, e.g. the toy ones of the tests, keep their own observation)."""
    policy: PolicyConfig
    ppo: PpoConfig

    def env_settings(self, env_id: str) -> dict[str, Any]:
        """Env keyword settings of this preset for ``env_id``: the BEV fields that differ from the paper's,
        for PlanRL envs; nothing for any other env."""
        if not env_id.startswith("PlanRL/"):
            return {}
        default, own = to_dict(BevConfig()), to_dict(self.bev)
        changed = {name: value for name, value in own.items() if value != default[name]}
        return {"bev": changed} if changed else {}


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", BevConfig(), PolicyConfig(), PPO_PRESETS["paper"]),
    "compact": Preset("compact", COMPACT_BEV, PolicyConfig(encoder="compact"), PPO_PRESETS["compact"]),
    "small": Preset("small", BevConfig(), PolicyConfig(), PPO_PRESETS["small"]),
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; one of {', '.join(PRESETS)}")
    return PRESETS[name]


def default_preset(has_gpu: bool) -> str:
    """``paper`` where the learner has a GPU, ``compact`` otherwise."""
    return "paper" if has_gpu else "compact"


def merged(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``top`` laid over it, tables merged key by key (a preset under a user's settings)."""
    result = dict(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(result.get(key), Mapping):
            result[key] = merged(result[key], value)
        else:
            result[key] = value
    return result

