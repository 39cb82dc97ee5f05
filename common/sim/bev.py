"""The bird's-eye-view observation: 15 uint8 channels around the ego, heading up (paper §III-B, Roach).

    channel (1-based)  content                                          values
    1                  drivable area                                    255
    2                  route ahead, drawn as a line                     255
    3                  lane boundaries                                  solid 255, dashed 120
    4-7                vehicles at t = -1.5, -1.0, -0.5, 0 s            255
    8-11               pedestrians at the same times, boxes x2          255
    12-15              stop lines of lights and stop signs, same times  green 80, yellow 170, red 255, stop 255

``BevConfig()`` is the paper's 192 px at 5 px/m; ``COMPACT_BEV`` draws the same 38.4 m field on 96 px at
2.5 px/m (the ``compact`` preset, common/presets.py), rendered directly rather than downsampled.

The static layers (1, 3) are rasterised once per town into a ``BevMap``; each step crops them around
the ego with one nearest-neighbour affine warp, whose cost does not depend on the town's size
(``../shared/notes/sumo.md`` §D). The dynamic layers are drawn on top in the image frame. Every time
slice is drawn relative to the *current* ego pose, so a parked car keeps its pixels while the ego moves.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import cv2
import numpy as np

from common.sim.state import (
    MIN_DRAWN_HALF_EXTENT,
    Boxes,
    EgoState,
    RoadMap,
    Signal,
    Snapshot,
    drawn_half_extents,
)

CHANNELS = 15
_SHIFT = 3
"""Fixed-point bits for OpenCV drawing: coordinates are given in 1/8 px, so boxes land sub-pixel exact."""
_SCALE = 1 << _SHIFT
_PAPER_SIZE_PX = 192
_PAPER_PIXELS_PER_METRE = 5.0
_PAPER_LENGTHS_PX = {"ego_from_bottom_px": 40, "route_thickness_px": 16, "lane_line_thickness_px": 1,
                     "signal_thickness_px": 6}
"""The paper's lengths at 5 px/m (8 m, 3.2 m, 0.2 m, 1.2 m); an unset BevConfig length is this in metres."""
_CORNER_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
"""(forward, left) signs of a box's corners, in drawing order."""


@dataclasses.dataclass(frozen=True)
class BevConfig:
    """Geometry and channel values of the BEV (DESIGN.md §3, ``roach_facts.md`` §1)."""

    size_px: int = 192
    """Width and height of the square image [px]. Given alone, the lengths below follow it: the paper's
    38.4 m field at ``size_px / 38.4`` px/m (96 px: 2.5 px/m, the compact preset's BEV)."""
    pixels_per_metre: float | None = None
    """Resolution [px/m]; unset: the paper's 38.4 m field on ``size_px`` (5 px/m at 192 px)."""
    ego_from_bottom_px: int | None = None
    """Rows between the ego's box centre and the bottom edge [px]; unset: 8 m at ``pixels_per_metre`` (40 px
    at 5 px/m: 8 m behind, 30.4 m ahead), refused where 8 m is not a whole number of pixels."""
    history_steps: tuple[int, ...] = (15, 10, 5, 0)
    """Steps back (at 10 Hz) of the four time slices of channels 4-15: t = -1.5, -1.0, -0.5, 0 s."""
    route_ahead_m: float = 80.0
    """Length of route drawn ahead of the ego [m] (Roach: the next 80 waypoints at 1 m)."""
    route_thickness_px: int | None = None
    """Width of the route line [px]; unset: 3.2 m (Roach), 16 px at 5 px/m."""
    lane_line_thickness_px: int | None = None
    """Width of lane boundary lines in the map raster [px]; unset: 0.2 m, at least 1 px (1 px at 5 px/m)."""
    solid_line_value: int = 255
    dashed_line_value: int = 120
    vehicle_scale: float = 1.0
    """Box size factor for vehicles."""
    pedestrian_scale: float = 2.0
    """Box size factor for pedestrians (paper: twice the actual size)."""
    min_half_extent_m: float = MIN_DRAWN_HALF_EXTENT
    """Lower bound on each half-extent after scaling [m] (Roach)."""
    signal_thickness_px: int | None = None
    """Width of drawn stop lines [px]; unset: 1.2 m (Roach), 6 px at 5 px/m."""
    signal_range_m: float = 50.0
    """Stop lines farther than this from the ego are not drawn [m] (Roach)."""
    green_value: int = 80
    yellow_value: int = 170
    red_value: int = 255
    stop_sign_value: int = 255
    """Value of a stop sign the ego still owes a stop at; a served one (state "off") is not drawn."""
    map_margin_m: float = 2.0
    """Empty border around the town in the map raster [m]."""
    max_map_px: int = 20000
    """Largest map raster side [px]; a bigger town is refused rather than eating memory (4 km at 5 px/m)."""

    def __post_init__(self) -> None:
        if self.size_px < 16:
            raise ValueError(f"size_px must be at least 16, got {self.size_px}")
        self._fill_unset_lengths()
        if not self.pixels_per_metre > 0:
            raise ValueError(f"pixels_per_metre must be positive, got {self.pixels_per_metre}")
        if not 0 <= self.ego_from_bottom_px < self.size_px:
            raise ValueError(f"ego_from_bottom_px must be in [0, size_px), got {self.ego_from_bottom_px}")
        if len(self.history_steps) != 4 or any(k < 0 for k in self.history_steps):
            raise ValueError(f"history_steps must be four non-negative step counts, got {self.history_steps}")
        if list(self.history_steps) != sorted(self.history_steps, reverse=True):
            raise ValueError(f"history_steps must run from oldest to newest, got {self.history_steps}")
        for name in ("route_thickness_px", "lane_line_thickness_px", "signal_thickness_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1 px, got {getattr(self, name)}")
        for name in ("solid_line_value", "dashed_line_value", "green_value", "yellow_value", "red_value",
                     "stop_sign_value"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be in [1, 255], got {getattr(self, name)}")
        if not (self.vehicle_scale > 0 and self.pedestrian_scale > 0 and self.min_half_extent_m >= 0):
            raise ValueError("box scales must be positive and min_half_extent_m non-negative")
        if self.route_ahead_m <= 0 or self.signal_range_m <= 0 or self.map_margin_m < 0:
            raise ValueError("route_ahead_m and signal_range_m must be positive, map_margin_m non-negative")

    def _fill_unset_lengths(self) -> None:
        """Give each unset length its paper value in metres at this resolution, so that a size alone
        (``bev={"size_px": 96}``) keeps the paper's field instead of cutting it to ``size_px`` at 5 px/m."""
        if self.pixels_per_metre is None:
            object.__setattr__(self, "pixels_per_metre", _PAPER_PIXELS_PER_METRE * self.size_px / _PAPER_SIZE_PX)
        factor = self.pixels_per_metre / _PAPER_PIXELS_PER_METRE
        if self.ego_from_bottom_px is None:
            row = _PAPER_LENGTHS_PX["ego_from_bottom_px"] * factor
            if not math.isclose(row, round(row)):
                raise ValueError(
                    f"the ego 8 m above the bottom edge is {row:.2f} px at {self.pixels_per_metre:g} px/m, not a "
                    f"whole pixel: set ego_from_bottom_px, or pixels_per_metre (a size_px that is a multiple of 24 "
                    f"keeps the paper's field, e.g. 96 or 144)")
            object.__setattr__(self, "ego_from_bottom_px", round(row))
        for name in ("route_thickness_px", "lane_line_thickness_px", "signal_thickness_px"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, max(1, round(_PAPER_LENGTHS_PX[name] * factor)))

    @property
    def ego_pixel(self) -> tuple[float, float]:
        """(column, row) of the ego's box centre in the image [px]."""
        return self.size_px / 2, float(self.size_px - self.ego_from_bottom_px)

    @property
    def history_length(self) -> int:
        """Snapshots the caller must keep so the oldest slice is available."""
        return self.history_steps[0] + 1

    def scaled(self, size_px: int) -> BevConfig:
        """The same field of view and ego placement drawn on a ``size_px`` square (e.g. 96: 2.5 px/m).

        Every length in pixels scales with the image, rounded and kept at least 1 px, so the route stays
        a 3.2 m band and stop lines 1.2 m wide; box sizes are set in metres and need no change. Refused
        where the ego row would not land on a whole pixel (the crop would shift the ego off its box).
        """
        factor = size_px / self.size_px
        ego_row = self.ego_from_bottom_px * factor
        if size_px < 16 or not math.isclose(ego_row, round(ego_row)):
            raise ValueError(
                f"cannot draw a {self.size_px} px BEV on {size_px} px: need at least 16 px and a size that "
                f"puts the ego on a whole pixel ({self.ego_from_bottom_px} x {size_px}/{self.size_px})"
            )

        def pixels(value: int) -> int:
            return max(1, round(value * factor))

        return dataclasses.replace(
            self, size_px=size_px, pixels_per_metre=self.pixels_per_metre * factor,
            ego_from_bottom_px=round(ego_row), route_thickness_px=pixels(self.route_thickness_px),
            lane_line_thickness_px=pixels(self.lane_line_thickness_px),
            signal_thickness_px=pixels(self.signal_thickness_px),
        )

    def signal_value(self, signal: Signal) -> int:
        """Pixel value of a stop line in channels 12-15; 0 means it is not drawn."""
        return {
            "green": self.green_value,
            "yellow": self.yellow_value,
            "red": self.red_value,
            "stop": self.stop_sign_value,
        }.get(signal.state, 0)


COMPACT_BEV = BevConfig().scaled(96)
"""96 px, 2.5 px/m, ego 20 px above the bottom, route 8 px, stop lines 3 px, lane lines 1 px (0.4 m)."""


def world_to_pixels(points: np.ndarray, ego_x: float, ego_y: float, ego_yaw: float,
                    config: BevConfig) -> np.ndarray:
    """(N, 2) world points [m] to (N, 2) image (column, row) [px] for an ego at (x, y, yaw)."""
    cos_yaw, sin_yaw = math.cos(ego_yaw), math.sin(ego_yaw)
    ppm = config.pixels_per_metre
    col0, row0 = config.ego_pixel
    # forward (cos, sin) points up the image, left (-sin, cos) points to the image's left
    rotation = ppm * np.array([[sin_yaw, -cos_yaw], [-cos_yaw, -sin_yaw]])
    return (points - (ego_x, ego_y)) @ rotation + (col0, row0)


class BevMap:
    """A town's static layers (drivable area, lane boundaries) rasterised once at the BEV resolution.

    Build one per town and keep it: it costs a fraction of a second and 2 bytes per map pixel
    (about 30 MB for a 800 m square town), and every BEV of that town is cropped from it.
    """

    def __init__(self, road_map: RoadMap, config: BevConfig = BevConfig()) -> None:
        self.name = road_map.name
        self.config = config
        ppm = config.pixels_per_metre
        x_min, y_min, x_max, y_max = road_map.bounds
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f"road map {road_map.name!r} has empty bounds {road_map.bounds}")
        self.origin_x = x_min - config.map_margin_m
        self.origin_y = y_max + config.map_margin_m
        width = int(math.ceil((x_max - x_min + 2 * config.map_margin_m) * ppm)) + 1
        height = int(math.ceil((y_max - y_min + 2 * config.map_margin_m) * ppm)) + 1
        if max(width, height) > config.max_map_px:
            raise ValueError(
                f"road map {road_map.name!r} needs a {width}x{height} px raster, over max_map_px="
                f"{config.max_map_px}; raise BevConfig.max_map_px or split the town"
            )
        self.drivable = np.zeros((height, width), np.uint8)
        self.lanes = np.zeros((height, width), np.uint8)
        # one call per polygon: a single fillPoly over several polygons fills their overlaps even-odd,
        # which would punch holes where junction and lane surfaces meet
        for polygon in road_map.drivable:
            cv2.fillPoly(self.drivable, [self._fixed_point(polygon)], 255, cv2.LINE_8, _SHIFT)
        # dashed after solid: where they meet the dashed value wins, as in Roach
        for lines, value in ((road_map.solid_lines, config.solid_line_value),
                             (road_map.dashed_lines, config.dashed_line_value)):
            if lines:
                cv2.polylines(self.lanes, [self._fixed_point(line) for line in lines], False, value,
                              config.lane_line_thickness_px, cv2.LINE_8, _SHIFT)

    def _fixed_point(self, points: np.ndarray) -> np.ndarray:
        ppm = self.config.pixels_per_metre
        pixels = np.stack([(points[:, 0] - self.origin_x) * ppm, (self.origin_y - points[:, 1]) * ppm], axis=1)
        return np.round(pixels * _SCALE).astype(np.int32)

    def crop_transform(self, ego_x: float, ego_y: float, ego_yaw: float) -> np.ndarray:
        """2x3 affine matrix from map pixels to image pixels for an ego at (x, y, yaw)."""
        ppm = self.config.pixels_per_metre
        col0, row0 = self.config.ego_pixel
        cos_yaw, sin_yaw = math.cos(ego_yaw), math.sin(ego_yaw)
        # map pixel (c, r) is the world point (origin_x + c/ppm, origin_y - r/ppm); compose with world_to_pixels
        dx0 = self.origin_x - ego_x
        dy0 = self.origin_y - ego_y
        return np.array([
            [sin_yaw, cos_yaw, col0 + ppm * (sin_yaw * dx0 - cos_yaw * dy0)],
            [-cos_yaw, sin_yaw, row0 - ppm * (cos_yaw * dx0 + sin_yaw * dy0)],
        ])


def route_ahead(route_points: np.ndarray, route_arc: np.ndarray, distance_along: float,
                length_m: float) -> np.ndarray:
    """The route from ``distance_along`` to ``length_m`` further, as (K, 2) points with exact end points.

    ``route_arc`` is ``Route.arc_length``, computed once per route by the caller.
    """
    if len(route_points) < 2:
        return route_points.copy()
    start = float(np.clip(distance_along, route_arc[0], route_arc[-1]))
    end = min(start + length_m, float(route_arc[-1]))
    first, last = np.searchsorted(route_arc, [start, end], side="right")
    inner = route_points[first:last]
    ends = np.stack([np.interp([start, end], route_arc, route_points[:, i]) for i in range(2)], axis=1)
    return np.concatenate([ends[:1], inner, ends[1:]])


def render_bev(bev_map: BevMap, history: Sequence[Snapshot], route_points_ahead: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
    """The (15, H, W) uint8 observation for the newest snapshot in ``history``.

    ``history`` holds consecutive 10 Hz snapshots, oldest first; while it is shorter than
    ``config.history_length`` the oldest one stands in for the missing past (as Roach does).
    ``route_points_ahead`` is the route line to draw (see ``route_ahead``). ``out``, if given, is
    overwritten and returned.
    """
    if not history:
        raise ValueError("render_bev needs at least one snapshot")
    config = bev_map.config
    size = config.size_px
    if out is None:
        out = np.zeros((CHANNELS, size, size), np.uint8)
    elif out.shape != (CHANNELS, size, size) or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous uint8 array of shape {(CHANNELS, size, size)}")
    else:
        out[1:] = 0  # channel 0 is fully rewritten by the warp
    ego = history[-1].ego

    transform = bev_map.crop_transform(ego.x, ego.y, ego.yaw)
    cv2.warpAffine(bev_map.drivable, transform, (size, size), dst=out[0], flags=cv2.INTER_NEAREST,
                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    cv2.warpAffine(bev_map.lanes, transform, (size, size), dst=out[2], flags=cv2.INTER_NEAREST,
                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    if len(route_points_ahead) >= 2:
        route_px = world_to_pixels(route_points_ahead, ego.x, ego.y, ego.yaw, config)
        cv2.polylines(out[1], [np.round(route_px * _SCALE).astype(np.int32)], False, 255,
                      config.route_thickness_px, cv2.LINE_8, _SHIFT)

    # All time slices in one pass: per-call numpy overhead, not pixels, is what drawing boxes costs.
    groups, signals = [], []
    for slot, steps_back in enumerate(config.history_steps):
        frame = history[max(len(history) - 1 - steps_back, 0)]
        groups += [(3 + slot, frame.vehicles, config.vehicle_scale), (7 + slot, frame.pedestrians,
                                                                      config.pedestrian_scale)]
        signals.append((11 + slot, frame.signals))
    _draw_boxes(out, groups, ego, config)
    _draw_signals(out, signals, ego, config)
    return out


def _draw_boxes(out: np.ndarray, groups: Sequence[tuple[int, Boxes, float]], ego: EgoState,
                config: BevConfig) -> None:
    """Fill each (channel, boxes, size factor) group's boxes into ``out[channel]``."""
    groups = [group for group in groups if len(group[1])]
    if not groups:
        return
    ppm = config.pixels_per_metre
    xy = np.concatenate([boxes.xy for _, boxes, _ in groups])
    scales = np.concatenate([np.full(len(boxes), scale) for _, boxes, scale in groups])
    channels = np.concatenate([np.full(len(boxes), channel) for channel, boxes, _ in groups])
    length = np.concatenate([boxes.length for _, boxes, _ in groups])
    width = np.concatenate([boxes.width for _, boxes, _ in groups])
    yaw = np.concatenate([boxes.yaw for _, boxes, _ in groups])
    centre = world_to_pixels(xy, ego.x, ego.y, ego.yaw, config)
    half_length, half_width = drawn_half_extents(length, width, scales, config.min_half_extent_m)
    half_length, half_width = half_length * ppm, half_width * ppm
    relative_yaw = yaw - ego.yaw
    cos_yaw, sin_yaw = np.cos(relative_yaw), np.sin(relative_yaw)
    # the box's forward and left axes in image (column, row) space, scaled to its half-extents
    forward = np.empty_like(centre)
    forward[:, 0], forward[:, 1] = -sin_yaw * half_length, -cos_yaw * half_length
    left = np.empty_like(centre)
    left[:, 0], left[:, 1] = -cos_yaw * half_width, sin_yaw * half_width
    corners = (centre[:, None] + _CORNER_SIGNS[None, :, :1] * forward[:, None]
               + _CORNER_SIGNS[None, :, 1:] * left[:, None])
    reach = half_length + half_width
    size = config.size_px
    visible = ((centre > -reach[:, None]) & (centre < size + reach[:, None])).all(axis=1)
    # one convex fill per box: a shared fillPoly would XOR overlapping boxes (dense crowds, doubled size)
    polygons = np.round(corners[visible] * _SCALE).astype(np.int32)
    for channel, polygon in zip(channels[visible].tolist(), polygons):
        cv2.fillConvexPoly(out[channel], polygon, 255, cv2.LINE_8, _SHIFT)


def _draw_signals(out: np.ndarray, groups: Sequence[tuple[int, Sequence[Signal]]], ego: EgoState,
                  config: BevConfig) -> None:
    """Draw each (channel, signals) group's stop lines into ``out[channel]``."""
    drawn = []
    for channel, signals in groups:
        lit = [(config.signal_value(signal), channel, signal.line) for signal in signals]
        # brightest last, so a red line crossing a green one stays red
        drawn += sorted((item for item in lit if item[0]), key=lambda item: item[0])
    if not drawn:
        return
    lines = np.stack([line for _, _, line in drawn])
    middle = lines.mean(axis=1)
    near = np.hypot(middle[:, 0] - ego.x, middle[:, 1] - ego.y) <= config.signal_range_m
    ends = np.round(world_to_pixels(lines.reshape(-1, 2), ego.x, ego.y, ego.yaw, config) * _SCALE)
    ends = ends.astype(np.int32).reshape(-1, 2, 2)
    for (value, channel, _), (a, b), keep in zip(drawn, ends.tolist(), near.tolist()):
        if keep:
            cv2.line(out[channel], a, b, value, config.signal_thickness_px, cv2.LINE_8, _SHIFT)
