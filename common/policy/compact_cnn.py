"""The compact preset's BEV encoder: Roach's design cut down for a 96 px raster (common/presets.py).

    BEV (15, 96, 96) uint8, divided by 255
      conv 15→8 k5 s2, 8→16 k3 s2, 16→32 k3 s2, 32→64 k3 s2, 64→128 k3 s1 (no padding, ReLU)
      96 → 46 → 22 → 10 → 4 → 2, flattened to 128·2·2 = 512
    measurements (6,) → 256 → 256 (ReLU)
    concatenation (768) → 512 → 256 (ReLU)

Roach's six layers need at least 141 px per side; here the first layer keeps Roach's 5×5 stride-2 stem
and 8 channels (it reads 1 px lane lines and 3 px stop lines; at 2.5 px/m its 5 px span 2 m), and the
later layers drop to 3×3: each of the four output cells sees 65 px (26 m) and together they cover the
whole 38.4 m field; the stack fits rasters of 65 px and up. The measurement MLP, the fusion, the
initialisation, channels_last and bf16 convolutions are Roach's (the shared ``bev_encoder.BevEncoder``);
the output is the same 256 features, so the Beta and value heads are unchanged.

Why this one, measured in one run of ``benchmarks/bench_ppo.py``-style minibatch steps on the 2 shared
cores (bf16 + channels_last, 256 samples): it was the fastest of five 96 px candidates, 2-5× Roach's
CNN at 192 px. Stems with fewer multiply-adds were not faster under oneDNN: a 4×4 stride-4 patch stem
ran at 0.7× (16 channels) and 0.4× (32) of this, a 2×2 stride-2 one at 0.6×, a 3×3 stride-2 one at
0.9×; 16 stem channels instead of 8 at 0.6×.
"""

from __future__ import annotations

from common.policy.bev_encoder import BevEncoder

COMPACT_CONV_LAYERS: tuple[tuple[int, int, int], ...] = (
    # (out_channels, kernel, stride), as roach_cnn.CONV_LAYERS
    (8, 5, 2),
    (16, 3, 2),
    (32, 3, 2),
    (64, 3, 2),
    (128, 3, 1),
)


class CompactCnn(BevEncoder):
    """``forward(bev uint8 (B,C,H,W), measurements (B,M)) -> (B, 256)`` for rasters of 65 px and up."""

    def __init__(self, bev_shape: tuple[int, int, int], measurement_size: int, *, channels_last: bool = False,
                 bf16_convolutions: bool = False) -> None:
        super().__init__(bev_shape, measurement_size, COMPACT_CONV_LAYERS, channels_last=channels_last,
                         bf16_convolutions=bf16_convolutions)
