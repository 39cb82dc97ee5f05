"""A town's drivable area as a raster, for fast point-in-road tests: neutral geometry that the rules
read, built from any backend's ``RoadMap`` (SUMO's in ``common.sim.sumo.town_index``)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from common.sim.state import RoadMap


@dataclasses.dataclass(frozen=True)
class DrivableArea:
    """The drivable polygons rasterised once, for fast point-in-road tests (collision_static)."""

    mask: np.ndarray
    """(H, W) uint8, 1 on the road (grown by the tolerance); row 0 is y_min."""
    origin: tuple[float, float]
    resolution: float
    """[m/px]."""

    @staticmethod
    def from_road_map(road_map: RoadMap, resolution: float = 0.2, tolerance: float = 0.3) -> DrivableArea:
        """``tolerance`` [m] grows the road so grazing a kerb by a few centimetres does not count."""
        x_min, y_min, x_max, y_max = road_map.bounds
        margin = 5.0
        origin = (x_min - margin, y_min - margin)
        width = int(np.ceil((x_max - x_min + 2 * margin) / resolution))
        height = int(np.ceil((y_max - y_min + 2 * margin) / resolution))
        mask = np.zeros((height, width), np.uint8)
        shift = 3  # fixed-point sub-pixel vertices
        scale = (1 << shift) / resolution
        polygons = [
            np.round((polygon - origin) * scale).astype(np.int32).reshape(-1, 1, 2) for polygon in road_map.drivable
        ]
        for polygon in polygons:  # one call per polygon: a single call would XOR overlapping ones
            cv2.fillPoly(mask, [polygon], 1, lineType=cv2.LINE_8, shift=shift)
        grow = int(round(tolerance / resolution))
        if grow > 0:
            mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1)))
        return DrivableArea(mask, origin, resolution)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: each (x, y) point lies on the road."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        col = np.floor((points[:, 0] - self.origin[0]) / self.resolution).astype(int)
        row = np.floor((points[:, 1] - self.origin[1]) / self.resolution).astype(int)
        inside = (row >= 0) & (row < self.mask.shape[0]) & (col >= 0) & (col < self.mask.shape[1])
        result = np.zeros(len(points), bool)
        result[inside] = self.mask[row[inside], col[inside]] > 0
        return result
