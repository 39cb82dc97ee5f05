"""The PlanRL policy: a feature trunk, a Beta policy head and a value head, built by composition.

    obs ─► trunk ─┬─► policy head 256→256→256 ─► α, β  (A each, softplus, common.policy.beta)
                  └─► value head  256→256→256→1

The trunk follows the observation space (paper §III-B "Network Architecture"):
- ``Dict(bev=Box(uint8, (C, H, W)), measurements=Box((M,)))`` → the BEV encoder that
  ``PolicyConfig.encoder`` names in ``ENCODERS``: Roach's CNN (``roach_cnn.RoachCnn``), or its cut-down
  version for 96 px (``compact_cnn.CompactCnn``); both are a ``bev_encoder.BevEncoder`` with their own
  layer table, and the policy calls them alike;
- a flat ``Box((N,))`` → a small MLP, for tests and small control tasks.
The action space is any bounded ``Box((A,))``; the same network serves the plan mode ([a_lon, a_lat])
and the control mode ([acceleration, steer]): only the bounds differ. Dimension 0 is longitudinal and
dimension 1 lateral in both, which is what the exploration prior relies on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from common.config import ConfigError
from common.policy import beta as beta_dist
from common.policy.bev_encoder import BevEncoder
from common.policy.compact_cnn import CompactCnn
from common.policy.roach_cnn import RoachCnn

FLAT_OBSERVATION_KEY = "obs"
"""Key under which a flat Box observation travels in a Segment's observations dict."""
BEV_OBSERVATION_KEYS = ("bev", "measurements")
"""Keys of a BEV observation, in the order the encoder takes them."""
ENCODERS: dict[str, type[BevEncoder]] = {"roach": RoachCnn, "compact": CompactCnn}
"""BEV encoder by ``PolicyConfig.encoder``."""


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Network sizes and CPU speed settings of the policy (paper §III-B; roach_facts.md §4)."""

    head_hidden: int = 256
    """Width of the two hidden layers of the policy head and of the value head (Roach: 256)."""
    encoder: Literal["roach", "compact"] = "roach"
    """BEV encoder: "roach" (Roach's CNN, rasters of 141 px and up: the paper's 192) or "compact"
    (``compact_cnn.CompactCnn``, for the compact preset's 96 px). Checkpoints written before this
    setting existed load as "roach"."""
    mlp_hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of the MLP trunk used for flat Box observations (not used with a BEV)."""
    channels_last: bool = True
    """Run the BEV convolutions in channels_last layout (same numbers, ~1.4× faster on CPU)."""
    bf16_convolutions: Literal["auto", "on", "off"] = "auto"
    """bf16 autocast over the BEV convolutions only; "auto": on where the CPU has native bf16
    (AVX512-BF16/AMX), off otherwise (emulated bf16 is slower than fp32)."""

    def __post_init__(self) -> None:
        if self.head_hidden <= 0:
            raise ConfigError(f"head_hidden must be positive, got {self.head_hidden}")
        if not self.mlp_hidden or any(width <= 0 for width in self.mlp_hidden):
            raise ConfigError(f"mlp_hidden must be a non-empty list of positive widths, got {self.mlp_hidden}")
        if self.encoder not in ENCODERS:
            raise ConfigError(f"encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if self.bf16_convolutions not in ("auto", "on", "off"):
            raise ConfigError(f"bf16_convolutions must be auto, on or off, got {self.bf16_convolutions!r}")


SPEED_SETTINGS = ("channels_last", "bf16_convolutions")
"""PolicyConfig fields that change how the network computes, not its weights."""


def cpu_has_native_bf16() -> bool:
    """True where oneDNN runs bf16 natively on this CPU (the only case where bf16 beats fp32)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def has_native_bf16(device: torch.device) -> bool:
    """Whether bf16 convolutions beat fp32 on ``device``: a GPU that supports bf16, or a CPU with native bf16."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and cpu_has_native_bf16()


def bf16_convolutions_on(config: PolicyConfig, device: torch.device) -> bool:
    """Whether ``config``'s BEV convolutions run in bf16 on ``device`` ("auto": where it is native there)."""
    return config.bf16_convolutions == "on" or (config.bf16_convolutions == "auto" and has_native_bf16(device))


class ActOutput(NamedTuple):
    """What ``Policy.act`` returns for a batch of B observations (numpy, on the CPU)."""

    action: np.ndarray
    """(B, A) float32, in the env's units (rescaled to the action space bounds)."""
    unit_action: np.ndarray
    """(B, A) float32 in (0, 1): what PPO stores and scores."""
    log_prob: np.ndarray
    """(B,) float32, summed over action dimensions."""
    value: np.ndarray
    """(B,) float32."""


class Evaluation(NamedTuple):
    """What ``Policy.evaluate`` returns (tensors, with gradients)."""

    log_prob: torch.Tensor
    """(B,) summed over action dimensions."""
    entropy: torch.Tensor
    """(B,) summed over action dimensions."""
    value: torch.Tensor
    """(B,)."""
    alpha: torch.Tensor
    """(B, A)."""
    beta: torch.Tensor
    """(B, A)."""


class MlpTrunk(nn.Module):
    """Flat observation → features, ReLU MLP."""

    def __init__(self, input_size: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [nn.Linear(input_size, width), nn.ReLU()]
            input_size = width
        self.layers = nn.Sequential(*layers)
        self.output_size = input_size

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.layers(observation.float())


def _mlp(input_size: int, hidden: int, output_size: int | None) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(input_size, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()]
    if output_size is not None:
        layers.append(nn.Linear(hidden, output_size))
    return nn.Sequential(*layers)


class Policy(nn.Module):
    """Trunk + Beta head + value head. Build with ``Policy.build(config, observation_space, action_space)``."""

    def __init__(
        self,
        trunk: nn.Module,
        action_low: np.ndarray,
        action_high: np.ndarray,
        config: PolicyConfig,
        observation_keys: tuple[str, ...],
    ) -> None:
        super().__init__()
        action_size = len(action_low)
        self.config = config
        self.observation_keys = observation_keys
        self.trunk = trunk
        self.policy_head = _mlp(trunk.output_size, config.head_hidden, None)
        self.alpha_layer = nn.Linear(config.head_hidden, action_size)
        self.beta_layer = nn.Linear(config.head_hidden, action_size)
        self.value_head = _mlp(trunk.output_size, config.head_hidden, 1)
        # Buffers travel with .to(device) but are not weights; kept out of state_dict (persistent=False)
        # so the weights that go on the wire are exactly the learnable tensors.
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32), persistent=False)
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32), persistent=False)

    @staticmethod
    def build(config: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> Policy:
        if not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1:
            raise ValueError(f"the action space must be a 1-D Box, got {action_space}")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"the Beta policy needs finite action bounds, got {action_space}")
        if isinstance(observation_space, gym.spaces.Dict):
            keys = set(observation_space.spaces)
            if keys != {"bev", "measurements"}:
                raise ValueError(f"a Dict observation needs exactly the keys bev and measurements, got {sorted(keys)}")
            bev_space = observation_space["bev"]
            measurement_space = observation_space["measurements"]
            if len(bev_space.shape) != 3 or len(measurement_space.shape) != 1:
                raise ValueError(
                    f"bev must be (C, H, W) and measurements (M,), got {bev_space.shape} and {measurement_space.shape}"
                )
            bf16 = bf16_convolutions_on(config, torch.device("cpu"))  # built on the CPU; a learner may move it
            trunk: nn.Module = ENCODERS[config.encoder](
                tuple(bev_space.shape),
                measurement_space.shape[0],
                channels_last=config.channels_last,
                bf16_convolutions=bf16,
            )
            observation_keys: tuple[str, ...] = BEV_OBSERVATION_KEYS
        elif isinstance(observation_space, gym.spaces.Box) and len(observation_space.shape) == 1:
            trunk = MlpTrunk(observation_space.shape[0], config.mlp_hidden)
            observation_keys = (FLAT_OBSERVATION_KEY,)
        else:
            raise ValueError(
                f"unsupported observation space {observation_space}: use Dict(bev, measurements) or a flat Box"
            )
        return Policy(trunk, action_space.low, action_space.high, config, observation_keys)

    @property
    def device(self) -> torch.device:
        return self.action_low.device

    @property
    def bev_encoder(self) -> BevEncoder | None:
        """The trunk where the observation is a BEV (its ``conv_input`` prepares one for it), else None."""
        return self.trunk if self.observation_keys == BEV_OBSERVATION_KEYS else None

    def set_bf16_convolutions(self, enabled: bool) -> None:
        """Switch the BEV convolutions between bf16 autocast and fp32 (no effect on an MLP trunk)."""
        if self.bev_encoder is not None:
            self.bev_encoder.bf16_convolutions = enabled

    def as_tensors(self, observations: Any) -> dict[str, torch.Tensor]:
        """A batch of observations (dict of arrays/tensors, or one array for a flat Box) as tensors on device."""
        if not isinstance(observations, Mapping):
            if self.observation_keys != (FLAT_OBSERVATION_KEY,):
                raise ValueError(f"this policy needs a dict observation with keys {self.observation_keys}")
            observations = {FLAT_OBSERVATION_KEY: observations}
        missing = [key for key in self.observation_keys if key not in observations]
        if missing:
            raise ValueError(f"observation is missing {missing}; expected keys {self.observation_keys}")
        return {key: torch.as_tensor(observations[key], device=self.device) for key in self.observation_keys}

    def features(self, observations: Any) -> torch.Tensor:
        tensors = self.as_tensors(observations)
        return self.trunk(*(tensors[key] for key in self.observation_keys))

    def forward(self, observations: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(α (B, A), β (B, A), value (B,))."""
        features = self.features(observations)
        hidden = self.policy_head(features)
        alpha = beta_dist.concentration(self.alpha_layer(hidden))
        beta = beta_dist.concentration(self.beta_layer(hidden))
        value = self.value_head(features).squeeze(-1)
        return alpha, beta, value

    def act_one(self, observation: Mapping[str, np.ndarray], deterministic: bool = False) -> np.ndarray:
        """The action for one observation, not a batch: how a single env is driven (evaluation, rendering)."""
        batch = {key: np.asarray(value)[None] for key, value in observation.items()}
        return self.act(batch, deterministic).action[0]

    def act(self, observations: Any, deterministic: bool = False) -> ActOutput:
        """Actions for a batch: a Beta sample (or the mode when deterministic) with its log-prob and value."""
        with torch.inference_mode():
            alpha, beta, value = self(observations)
            unit = beta_dist.mode(alpha, beta) if deterministic else beta_dist.sample(alpha, beta)
            log_prob = beta_dist.log_prob(alpha, beta, unit).sum(-1)
            action = beta_dist.to_action(unit, self.action_low, self.action_high)
        return ActOutput(
            action=action.cpu().numpy().astype(np.float32),
            unit_action=unit.cpu().numpy().astype(np.float32),
            log_prob=log_prob.cpu().numpy().astype(np.float32),
            value=value.cpu().numpy().astype(np.float32),
        )

    def predict_value(self, observations: Any) -> np.ndarray:
        """(B,) float32 state values, e.g. to bootstrap a truncated episode from its final observation."""
        with torch.inference_mode():
            return self.value_head(self.features(observations)).squeeze(-1).cpu().numpy().astype(np.float32)

    def evaluate(self, observations: Any, unit_action: torch.Tensor) -> Evaluation:
        """Score stored unit actions under the current weights (for the PPO loss; keeps gradients)."""
        alpha, beta, value = self(observations)
        unit_action = torch.as_tensor(unit_action, device=self.device, dtype=torch.float32)
        log_prob = beta_dist.log_prob(alpha, beta, unit_action).sum(-1)
        entropy = beta_dist.entropy(alpha, beta).sum(-1)
        return Evaluation(log_prob, entropy, value, alpha, beta)
