"""Roach's bird's-eye-view encoder (XtMaCNN, DESIGN.md §4; roach_facts.md §4): BEV + measurements → 256.

    BEV (15, 192, 192) uint8, divided by 255
      conv 15→8 k5 s2, 8→16 k5 s2, 16→32 k5 s2, 32→64 k3 s2, 64→128 k3 s2, 128→256 k3 s1 (no padding, ReLU)
      192 → 94 → 45 → 21 → 10 → 4 → 2, flattened to 256·2·2 = 1024
    measurements (6,) → 256 → 256 (ReLU)
    concatenation (1280) → 512 → 256 (ReLU)

Another raster size of at least 141 px works unchanged; a smaller raster needs fewer or smaller layers
(``compact_cnn.CompactCnn`` for 96 px). The measurement MLP, the fusion, the initialisation and the CPU
speed-ups are the shared ``bev_encoder.BevEncoder``.
"""

from __future__ import annotations

from common.policy.bev_encoder import BevEncoder

CONV_LAYERS: tuple[tuple[int, int, int], ...] = (
    # (out_channels, kernel, stride); the input channel count is the previous layer's output
    (8, 5, 2),
    (16, 5, 2),
    (32, 5, 2),
    (64, 3, 2),
    (128, 3, 2),
    (256, 3, 1),
)


class RoachCnn(BevEncoder):
    """``forward(bev uint8 (B,C,H,W), measurements (B,M)) -> (B, 256)`` for rasters of 141 px and up."""

    def __init__(self, bev_shape: tuple[int, int, int], measurement_size: int, *, channels_last: bool = False,
                 bf16_convolutions: bool = False) -> None:
        super().__init__(bev_shape, measurement_size, CONV_LAYERS, channels_last=channels_last,
                         bf16_convolutions=bf16_convolutions)
