"""The compact BEV (96 px, 2.5 px/m) is the paper's 192 px picture at half the resolution, channel by channel.

One staged scene (a turned ego on a two-lane road, a route that turns, moving cars, walkers large
enough that their doubling shows, a red and a green stop line) is drawn at both sizes. Each channel of
the 96 px picture must match the 192 px one reduced 2×2: the same values (dashed 120 vs solid 255, the
signal colours), every lit pixel within one pixel of a lit one of the other, and the same area to a
tolerance. The comparison is also shown to fail for 96 px configs that get one thing wrong.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from common.sim.bev import COMPACT_BEV, BevConfig, BevMap, render_bev, route_ahead
from common.sim.state import Route
from tests.sim.staged import boxes, ego_state, light, snapshot, straight_road

AREA_RATIO = (0.6, 1.3)
"""Accepted (192 px area / 4) / (96 px area) per filled channel: shapes drawn with whole pixels at 96 px
gain up to a pixel of rim, so the small picture runs a little fuller (stop lines most: 3 px wide)."""
LANES = 2


def draw_scene(config: BevConfig) -> np.ndarray:
    straight = np.stack([np.arange(-10.0, 10.0), np.zeros(20)], axis=1)
    angles = np.linspace(0, math.pi / 2, 16)
    arc = np.stack([10 + 10 * np.sin(angles), 10 - 10 * np.cos(angles)], axis=1)
    north = np.stack([np.full(20, 20.0), np.arange(11.0, 31.0)], axis=1)
    route = Route(points=np.concatenate([straight, arc, north]), lanes=("a",))
    ego = ego_state(x=0.0, y=-1.75, yaw=0.25)
    history = [
        snapshot(ego,
                 vehicles=boxes((6.0 + 0.5 * k, 1.75, 0.0, 4.5, 1.9), (-4.0, -1.75, 0.1, 4.0, 2.0)),
                 pedestrians=boxes((8.0, -6.0 + 0.1 * k, 1.5, 1.2, 1.2), (14.0, 4.5, 0.0, 1.0, 1.0)),
                 signals=(light(18.0, "red", y=-1.75), light(18.0, "green", y=1.75)))
        for k in range(16)
    ]
    line = route_ahead(route.points, route.arc_length, 10.0, config.route_ahead_m)
    return render_bev(BevMap(straight_road(), config), history, line)


def channel_problems(large: np.ndarray, small: np.ndarray) -> list[str]:
    """What differs, channel by channel, between a (15, 2N, 2N) BEV and a (15, N, N) one."""
    size = small.shape[1]
    problems = []
    near = np.ones((3, 3), np.uint8)
    for channel, (big, little) in enumerate(zip(large, small)):
        # a 2x2 block is lit where any of its pixels is: keeps 1 px lines and their values
        pooled = big.reshape(size, 2, size, 2).max(axis=(1, 3))
        if set(np.unique(pooled)) != set(np.unique(little)):
            problems.append(f"channel {channel + 1}: values {np.unique(pooled)} vs {np.unique(little)}")
            continue
        for value in np.unique(little)[1:]:
            for name, one, other in (("192", pooled, little), ("96", little, pooled)):
                reach = cv2.dilate((other == value).astype(np.uint8), near)
                stray = np.count_nonzero((one == value) & (reach == 0))
                if stray:
                    problems.append(f"channel {channel + 1}: {stray} px of value {value} in the {name} px "
                                    "picture are more than 1 px from the other")
        if channel != LANES and little.any():
            ratio = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA).sum() / float(little.sum())
            if not AREA_RATIO[0] <= ratio <= AREA_RATIO[1]:
                problems.append(f"channel {channel + 1}: area ratio {ratio:.2f} outside {AREA_RATIO}")
    return problems


@pytest.fixture(scope="module")
def large() -> np.ndarray:
    return draw_scene(BevConfig())


def test_compact_config_keeps_the_field_of_view_and_ego_placement():
    paper = BevConfig()
    assert COMPACT_BEV.size_px == 96 and COMPACT_BEV.pixels_per_metre == 2.5
    for config in (paper, COMPACT_BEV):
        assert config.size_px / config.pixels_per_metre == pytest.approx(38.4)
        assert config.ego_from_bottom_px / config.pixels_per_metre == pytest.approx(8.0)
        assert config.route_thickness_px / config.pixels_per_metre == pytest.approx(3.2)
    assert COMPACT_BEV.pedestrian_scale == paper.pedestrian_scale == 2.0


def test_every_channel_at_96_px_is_the_192_px_picture_at_half_resolution(large):
    small = draw_scene(COMPACT_BEV)
    assert small.shape == (15, 96, 96)
    assert all(small[channel].any() for channel in range(15)), "the scene must light every channel"
    assert channel_problems(large, small) == []


@pytest.mark.parametrize("wrong", [
    dict(route_thickness_px=16),  # the route twice as wide in metres
    dict(ego_from_bottom_px=40),  # the ego 8 m too far up
    dict(pedestrian_scale=1.0),  # walkers at their real size
    dict(dashed_line_value=255),  # dashed lines look solid
    dict(pixels_per_metre=2.4),  # a slightly wider field
])
def test_the_comparison_catches_a_96_px_config_that_gets_one_thing_wrong(large, wrong):
    assert channel_problems(large, draw_scene(dataclasses.replace(COMPACT_BEV, **wrong)))


def test_scaling_refuses_a_size_that_moves_the_ego_off_a_whole_pixel():
    with pytest.raises(ValueError, match="whole pixel"):
        BevConfig().scaled(100)
    assert BevConfig().scaled(144).ego_from_bottom_px == 30
