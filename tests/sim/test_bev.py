"""The BEV raster: each channel shows what it should in staged scenes (known pixels, not just shapes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.bev import CHANNELS, BevConfig, BevMap, render_bev, route_ahead, world_to_pixels
from common.sim.state import Route
from tests.sim.staged import boxes, ego_state, light, snapshot, straight_road, straight_route

CONFIG = BevConfig()
NO_ROUTE = np.zeros((0, 2))


@pytest.fixture(scope="module")
def road() -> BevMap:
    return BevMap(straight_road(), CONFIG)


def test_world_to_pixels_puts_the_ego_40_px_above_the_bottom_heading_up():
    points = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 2.0], [-8.0, 0.0]])
    pixels = world_to_pixels(points, 0.0, 0.0, 0.0, CONFIG)
    # ahead is up, left is left, 5 px per metre, 8 m behind is the bottom edge
    np.testing.assert_allclose(pixels, [[96, 152], [96, 102], [86, 152], [96, 192]])
    # the same points seen by an ego at (3, 4) heading north, rotated accordingly
    north = np.array([[3.0, 4.0], [3.0, 14.0], [1.0, 4.0]])
    np.testing.assert_allclose(world_to_pixels(north, 3.0, 4.0, math.pi / 2, CONFIG), pixels[:3], atol=1e-9)


def test_map_crop_transform_agrees_with_world_to_pixels(road):
    rng = np.random.default_rng(0)
    world = rng.uniform(-50, 50, size=(20, 2))
    map_px = np.stack([(world[:, 0] - road.origin_x) * 5, (road.origin_y - world[:, 1]) * 5], axis=1)
    for ego_x, ego_y, ego_yaw in [(0, 0, 0), (12.5, -3, 0.7), (-40, 2, -2.9)]:
        matrix = road.crop_transform(ego_x, ego_y, ego_yaw)
        through_map = map_px @ matrix[:, :2].T + matrix[:, 2]
        np.testing.assert_allclose(through_map, world_to_pixels(world, ego_x, ego_y, ego_yaw, CONFIG), atol=1e-9)


def test_observation_shape_and_type(road):
    out = render_bev(road, [snapshot()], NO_ROUTE)
    assert out.shape == (CHANNELS, 192, 192) and out.dtype == np.uint8


def test_drivable_area_and_lane_boundaries_on_a_straight_road(road):
    out = render_bev(road, [snapshot(ego_state(x=0.0, y=-1.75))], NO_ROUTE)
    drivable, lanes = out[0], out[2]
    # ego in the right lane of a 7 m road heading east: road from 1.75 m right to 5.25 m left of the ego
    row = 100
    assert drivable[row, 96] == 255 and drivable[row, 96 - 25] == 255 and drivable[row, 96 + 8] == 255
    assert drivable[row, 96 + 12] == 0 and drivable[row, 96 - 30] == 0
    # solid edge 1.75 m right (col 104.75), dashed centre 1.75 m left (col 87.25), both full height
    assert lanes[row, 103:107].max() == 255 and lanes[row, 86:89].max() == 120
    assert set(np.unique(lanes)) == {0, 120, 255}
    assert (lanes[:, 86:89] == 120).any(axis=1).all()


def test_static_layers_turn_with_the_ego(road):
    out = render_bev(road, [snapshot(ego_state(yaw=math.pi / 2))], NO_ROUTE)
    # heading north across an east-west road: the road is a horizontal band 3.5 m either side of the ego
    assert out[0][152, :].min() == 255
    assert out[0][152 - 16, 96] == 255 and out[0][152 - 20, 96] == 0
    assert out[2][150:155, 10].max() == 120


def test_vehicle_ahead_fills_its_box_in_all_vehicle_channels(road):
    npc = boxes((10.0, 0.0, 0.0, 4.0, 2.0))
    out = render_bev(road, [snapshot(vehicles=npc)], NO_ROUTE)
    for channel in range(3, 7):
        box = out[channel]
        # 10 m ahead: rows 102 +- 10 (4 m long), cols 96 +- 5 (2 m wide)
        assert box[102, 96] == 255 and box[93, 96] == 255 and box[102, 100] == 255
        assert box[89, 96] == 0 and box[102, 103] == 0 and box[152, 96] == 0
        assert 180 <= np.count_nonzero(box) <= 240  # 20 x 10 px
    assert not out[7:].any()


def test_pedestrian_boxes_are_doubled_with_a_minimum_half_extent(road):
    walker = boxes((5.0, 3.0, 0.0, 0.5, 0.5))
    out = render_bev(road, [snapshot(pedestrians=walker)], NO_ROUTE)
    # 0.5 m box x2 = 1 m, raised to 1.6 m: 8 x 8 px centred 5 m ahead (row 127), 3 m left (col 81)
    box = out[10]
    assert box[127, 81] == 255 and 56 <= np.count_nonzero(box) <= 81
    assert box[127, 86] == 0 and box[121, 81] == 0
    assert not out[3:7].any() and not out[11:].any()


def test_box_outside_the_image_is_not_drawn(road):
    far = boxes((100.0, 0.0, 0.0, 4.0, 2.0), (0.0, 40.0, 0.0, 4.0, 2.0))
    assert not render_bev(road, [snapshot(vehicles=far)], NO_ROUTE)[3:7].any()


@pytest.mark.parametrize(("state", "value"), [("red", 255), ("yellow", 170), ("green", 80), ("stop", 255),
                                              ("off", 0)])
def test_stop_lines_carry_the_signal_state(road, state, value):
    out = render_bev(road, [snapshot(signals=(light(15.0, state),))], NO_ROUTE)
    # a 3.2 m stop line 15 m ahead: row 77, cols 88..104, 6 px thick
    for channel in range(11, 15):
        assert out[channel][77, 96] == value and out[channel][77, 90] == value
        assert out[channel][77, 110] == 0 and out[channel][70, 96] == 0
    assert set(np.unique(out[11:15])) <= {0, value}


def test_far_signals_are_not_drawn(road):
    out = render_bev(road, [snapshot(signals=(light(60.0, "red"),))], NO_ROUTE)
    assert not out[11:].any()


def test_history_slices_follow_a_moving_vehicle(road):
    # an NPC 5 m ahead driving at 5 m/s, ego parked: 16 snapshots at 10 Hz
    history = [snapshot(vehicles=boxes((5.0 + 0.5 * k, 0.0, 0.0, 4.0, 2.0)), time=0.1 * k) for k in range(16)]
    out = render_bev(road, history, NO_ROUTE)
    # slices at -1.5, -1.0, -0.5, 0 s show it 5, 7.5, 10 and 12.5 m ahead
    for slot, metres in enumerate([5.0, 7.5, 10.0, 12.5]):
        rows = np.flatnonzero(out[3 + slot][:, 96])
        assert abs(rows.mean() - (152 - 5 * metres)) < 1.0
    assert not np.array_equal(out[3], out[6])


def test_short_history_repeats_the_oldest_snapshot(road):
    history = [snapshot(vehicles=boxes((5.0 + 0.5 * k, 0.0, 0.0, 4.0, 2.0))) for k in range(3)]
    out = render_bev(road, history, NO_ROUTE)
    # 3 snapshots: slices -1.5 s, -1.0 s and -0.5 s all fall back to the first; 0 s is the third
    assert np.array_equal(out[3], out[4]) and np.array_equal(out[4], out[5])
    assert not np.array_equal(out[5], out[6])


def test_history_is_drawn_relative_to_the_current_ego_pose(road):
    parked = boxes((20.0, 0.0, 0.0, 4.0, 2.0))
    history = [snapshot(ego_state(x=0.5 * k), vehicles=parked) for k in range(16)]
    out = render_bev(road, history, NO_ROUTE)
    # the ego moved 7.5 m towards a parked car: every slice shows it at the same place, 12.5 m ahead
    for slot in range(4):
        assert np.array_equal(out[3 + slot], out[6])
    assert abs(np.flatnonzero(out[6][:, 96]).mean() - (152 - 62.5)) < 1.0


def test_route_line_follows_the_route_and_has_its_width(road):
    # straight for 10 m, then a 90 degree left turn of radius 10 m, then north
    straight = np.stack([np.arange(0.0, 10.0), np.zeros(10)], axis=1)
    angles = np.linspace(0, math.pi / 2, 16)
    arc = np.stack([10 + 10 * np.sin(angles), 10 - 10 * np.cos(angles)], axis=1)
    north = np.stack([np.full(20, 20.0), np.arange(11.0, 31.0)], axis=1)
    route = Route(points=np.concatenate([straight, arc, north]), lanes=("a",))
    line = route_ahead(route.points, route.arc_length, 0.0, CONFIG.route_ahead_m)
    out = render_bev(road, [snapshot()], line)
    channel = out[1]
    on_route = world_to_pixels(route.points, 0, 0, 0, CONFIG)
    inside = (on_route[:, 0] >= 0) & (on_route[:, 0] < 192) & (on_route[:, 1] >= 0) & (on_route[:, 1] < 192)
    cols, rows = np.round(on_route[inside]).astype(int).T
    assert (channel[rows, cols] == 255).all()
    # 16 px thick across the straight part, 5 m ahead (row 127)
    assert 15 <= np.count_nonzero(channel[127]) <= 17
    # nothing where the route does not go: 25 m straight ahead, past the turn
    assert channel[152 - 125, 96] == 0
    assert set(np.unique(channel)) == {0, 255}


def test_route_ahead_clips_to_the_requested_window():
    route = straight_route(200.0)
    window = route_ahead(route.points, route.arc_length, 12.3, 80.0)
    np.testing.assert_allclose(window[0], [-100 + 12.3, 0.0])
    np.testing.assert_allclose(window[-1], [-100 + 92.3, 0.0])
    assert np.all(np.diff(window[:, 0]) > 0)
    tail = route_ahead(route.points, route.arc_length, 190.0, 80.0)
    np.testing.assert_allclose(tail[[0, -1], 0], [90.0, 100.0])


def test_rotating_the_whole_scene_about_the_ego_leaves_the_dynamic_layers_unchanged(road):
    def scene(theta):
        c, s = math.cos(theta), math.sin(theta)
        turn = lambda x, y: (c * x - s * y, s * x + c * y)  # noqa: E731
        cars = boxes(*[(*turn(x, y), yaw + theta, 4.5, 1.9) for x, y, yaw in [(12, 3, 0.3), (-4, -6, 2.0)]])
        walkers = boxes((*turn(6, -4), theta, 0.6, 0.6))
        return snapshot(ego_state(yaw=theta), vehicles=cars, pedestrians=walkers)

    base = render_bev(road, [scene(0.0)], NO_ROUTE)
    turned = render_bev(road, [scene(2.1)], NO_ROUTE)
    for channel in (6, 10):
        difference = np.count_nonzero(base[channel] != turned[channel])
        assert difference <= 0.05 * np.count_nonzero(base[channel])  # only rounding at box edges


def test_out_buffer_is_fully_overwritten(road):
    scene = snapshot(vehicles=boxes((10.0, 0.0, 0.0, 4.0, 2.0)), signals=(light(15.0),))
    reference = render_bev(road, [scene], NO_ROUTE)
    buffer = np.full_like(reference, 7)
    assert render_bev(road, [scene], NO_ROUTE, out=buffer) is buffer
    np.testing.assert_array_equal(buffer, reference)
    with pytest.raises(ValueError, match="C-contiguous uint8"):
        render_bev(road, [scene], NO_ROUTE, out=np.zeros((15, 100, 100), np.uint8))


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="history_steps"):
        BevConfig(history_steps=(0, 5, 10, 15))
    with pytest.raises(ValueError, match="ego_from_bottom_px"):
        BevConfig(ego_from_bottom_px=192)
    with pytest.raises(ValueError, match="empty bounds"):
        BevMap(straight_road().__class__("x", (), (), (), (0, 0, 0, 0)))
