"""Roach's bird's-eye-view encoder (XtMaCNN, DESIGN.md §4; roach_facts.md §4): BEV + measurements → 256.

    BEV (15, 192, 192) uint8, divided by 255
      conv 15→8 k5 s2, 8→16 k5 s2, 16→32 k5 s2, 32→64 k3 s2, 64→128 k3 s2, 128→256 k3 s1 (no padding, ReLU)
      192 → 94 → 45 → 21 → 10 → 4 → 2, flattened to 256·2·2 = 1024
    measurements (6,) → 256 → 256 (ReLU)
    concatenation (1280) → 512 → 256 (ReLU)

The flatten size comes from a dummy pass, so another raster size (at least 141 px) works unchanged; a
smaller raster needs fewer or smaller layers (``compact_cnn.CompactCnn`` for 96 px).
Initialisation as Roach: Xavier-uniform with the ReLU gain on the convolutions, conv bias 0.1; linear
layers keep PyTorch's default.

Two CPU speed-ups, both measured in benchmarks/bench_ppo.py and checked against fp32 in
tests/policy/test_policy_network.py: channels_last memory layout, and bf16 autocast over the
convolutions only (they hold ~97 % of the multiply-adds); the fusion MLP and the heads stay fp32 so the
Beta log-probabilities that PPO compares across actor and learner keep full precision.
"""

from __future__ import annotations

import torch
from torch import nn

CONV_LAYERS: tuple[tuple[int, int, int], ...] = (
    # (out_channels, kernel, stride); the input channel count is the previous layer's output
    (8, 5, 2),
    (16, 5, 2),
    (32, 5, 2),
    (64, 3, 2),
    (128, 3, 2),
    (256, 3, 1),
)
MEASUREMENT_HIDDEN = 256
FUSION_HIDDEN = (512, 256)


def smallest_side(conv_layers: tuple[tuple[int, int, int], ...]) -> int:
    """Fewest pixels per side that leave one pixel after these unpadded convolutions (Roach's: 141)."""
    side = 1
    for _, kernel, stride in reversed(conv_layers):
        side = (side - 1) * stride + kernel
    return side


def _roach_conv_init(module: nn.Module) -> None:
    if isinstance(module, nn.Conv2d):
        nn.init.xavier_uniform_(module.weight, gain=nn.init.calculate_gain("relu"))
        nn.init.constant_(module.bias, 0.1)


class RoachCnn(nn.Module):
    """BEV CNN + measurement MLP + fusion; ``forward(bev uint8 (B,C,H,W), measurements (B,M)) -> (B, 256)``."""

    def __init__(
        self,
        bev_shape: tuple[int, int, int],
        measurement_size: int,
        *,
        channels_last: bool = False,
        bf16_convolutions: bool = False,
        conv_layers: tuple[tuple[int, int, int], ...] = CONV_LAYERS,
    ) -> None:
        """``conv_layers`` lets an encoder for another raster size (compact_cnn.py) reuse the rest."""
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = bev_shape[0]
        for out_channels, kernel, stride in conv_layers:
            layers += [nn.Conv2d(in_channels, out_channels, kernel, stride), nn.ReLU()]
            in_channels = out_channels
        layers.append(nn.Flatten())
        self.convolutions = nn.Sequential(*layers)
        with torch.no_grad():
            try:
                flat_size = self.convolutions(torch.zeros(1, *bev_shape)).shape[1]
            except RuntimeError as error:
                raise ValueError(
                    f"BEV shape {bev_shape} is too small for the {len(conv_layers)} unpadded convolutions of "
                    f"{type(self).__name__} (each side needs at least {smallest_side(conv_layers)} px)"
                ) from error
        self.measurements = nn.Sequential(
            nn.Linear(measurement_size, MEASUREMENT_HIDDEN),
            nn.ReLU(),
            nn.Linear(MEASUREMENT_HIDDEN, MEASUREMENT_HIDDEN),
            nn.ReLU(),
        )
        self.fusion = nn.Sequential(
            nn.Linear(flat_size + MEASUREMENT_HIDDEN, FUSION_HIDDEN[0]),
            nn.ReLU(),
            nn.Linear(FUSION_HIDDEN[0], FUSION_HIDDEN[1]),
            nn.ReLU(),
        )
        self.flat_size = flat_size
        self.output_size = FUSION_HIDDEN[1]
        self.apply(_roach_conv_init)
        self.channels_last = channels_last
        self.bf16_convolutions = bf16_convolutions
        if channels_last:
            self.convolutions.to(memory_format=torch.channels_last)

    def forward(self, bev: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
        # Layout change on the uint8 tensor and a direct bf16 conversion: a quarter and a half of the
        # memory traffic of doing both in fp32 (the same values: every uint8 is exact in bf16).
        image = bev.contiguous(memory_format=torch.channels_last) if self.channels_last else bev
        if self.bf16_convolutions:
            with torch.autocast(image.device.type, dtype=torch.bfloat16):
                bev_features = self.convolutions(image.to(torch.bfloat16) / 255.0)
            bev_features = bev_features.float()
        else:
            bev_features = self.convolutions(image.float() / 255.0)
        fused = torch.cat([bev_features, self.measurements(measurements.float())], dim=1)
        return self.fusion(fused)
