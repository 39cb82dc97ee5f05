"""The BEV encoder both presets share: unpadded ReLU convolutions from a layer table, a measurement MLP and
a fusion MLP, BEV (uint8) + measurements → 256 features (DESIGN.md §4; roach_facts.md §4).

    BEV (C, H, W) uint8, read as pixel / 255
      conv layers from the table (out_channels, kernel, stride), no padding, ReLU, flattened
    measurements (M,) → 256 → 256 (ReLU)
    concatenation → 512 → 256 (ReLU)

Which table is a setting of the policy (``PolicyConfig.encoder``, looked up in ``ENCODER_LAYERS``):
Roach's six layers for the paper's 192 px (``roach_cnn``), or five smaller ones for the compact
preset's 96 px (``compact_cnn``). The flatten size comes from a dummy pass.
Initialisation as Roach: Xavier-uniform with the ReLU gain on the convolutions, conv bias 0.1; linear
layers keep PyTorch's default.

CPU speed-ups, each checked against fp32 in tests/policy (measured in benchmarks/bench_ppo.py):
- channels_last memory layout for the convolutions;
- bf16 autocast over the convolutions only (they hold ~97 % of the multiply-adds); the fusion MLP and
  the heads stay fp32 so the Beta log-probabilities that PPO compares across actor and learner keep
  full precision;
- the 1/255 pixel scale is folded into the first layer's weights (conv(x/255, W) = conv(x, W/255)), so
  the BEV goes to the convolutions as its integer values: no pass over the picture for the division,
  and every uint8 value is exact in bf16;
- the BEV may arrive already converted (``conv_input``), so the learner can convert each minibatch into
  a buffer it reuses instead of allocating (and page-faulting) a fresh 70 MB picture per step.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MEASUREMENT_HIDDEN = 256
FUSION_HIDDEN = (512, 256)
PIXEL_SCALE = 1.0 / 255.0
"""A BEV pixel value v reads as v / 255 (folded into the first convolution)."""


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


class BevEncoder(nn.Module):
    """BEV CNN + measurement MLP + fusion; ``forward(bev (B,C,H,W), measurements (B,M)) -> (B, 256)``."""

    def __init__(
        self,
        bev_shape: tuple[int, int, int],
        measurement_size: int,
        conv_layers: tuple[tuple[int, int, int], ...],
        *,
        channels_last: bool = False,
        bf16_convolutions: bool = False,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = bev_shape[0]
        for out_channels, kernel, stride in conv_layers:
            # In place: a convolution's gradient needs its input, not its output (1-6 % of a step).
            layers += [nn.Conv2d(in_channels, out_channels, kernel, stride), nn.ReLU(inplace=True)]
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
        self.bev_shape = tuple(bev_shape)
        self.flat_size = flat_size
        self.output_size = FUSION_HIDDEN[1]
        self.apply(_roach_conv_init)
        self.channels_last = channels_last
        self.bf16_convolutions = bf16_convolutions
        if channels_last:
            self.convolutions.to(memory_format=torch.channels_last)

    @property
    def conv_dtype(self) -> torch.dtype:
        """The dtype the convolutions read the BEV in."""
        return torch.bfloat16 if self.bf16_convolutions else torch.float32

    def conv_input(self, bev: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """The uint8 BEV as the convolutions read it: pixel values in ``conv_dtype`` and the layout they run
        in; written into ``out`` (of that dtype, shape and layout) when given, so no fresh picture is made."""
        memory_format = torch.channels_last if self.channels_last else torch.contiguous_format
        if out is None:
            # Layout change on the uint8 tensor, then one conversion: a quarter of the traffic in float.
            return bev.contiguous(memory_format=memory_format).to(self.conv_dtype)
        return out.copy_(bev)

    def forward(self, bev: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
        """``bev``: pixel values 0..255 (uint8, or already in ``conv_dtype`` as ``conv_input`` makes them)."""
        image = bev if bev.dtype == self.conv_dtype else self.conv_input(bev)
        first = self.convolutions[0]
        if self.bf16_convolutions:
            with torch.autocast(image.device.type, dtype=torch.bfloat16):
                features = self.convolutions[1:](F.conv2d(image, first.weight * PIXEL_SCALE, first.bias, first.stride))
            features = features.float()
        else:
            features = self.convolutions[1:](F.conv2d(image, first.weight * PIXEL_SCALE, first.bias, first.stride))
        fused = torch.cat([features, self.measurements(measurements.float())], dim=1)
        return self.fusion(fused)
