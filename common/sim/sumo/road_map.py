"""A town's static geometry from its SUMO net: drivable polygons, lane markings, and a raster to test
whether points are on the road.

SUMO has no painted markings (``../shared/notes/sumo.md`` A5), so they are inferred per road: the right
border of the rightmost car lane and the left border of the leftmost one are solid (kerb and centre
line); borders between car lanes of one direction are dashed (the generated towns restrict no lane
changes, and sumolib does not read ``changeLeft``/``changeRight``). The drivable area is every car lane, internal
junction lanes included, widened to its lane width. SUMO's junction polygons are not used: they take in
the corners of the walking areas, so a car cutting a corner over the kerb would count as on the road.
Internal lanes do not quite tile a junction (slivers between fanning lanes, a hole where they cross), so
each junction also gets polygons for those gaps: its internal lanes rasterised finely, closed by a
disc of ``JUNCTION_CLOSE_RADIUS``, small enclosed holes filled. Every user of the road map (the off-road
test, the BEV) sees the same surface; the kerb corners stay off it, being wider than the disc.
"""

from __future__ import annotations

import cv2
import numpy as np
import sumolib

from common.sim.state import RoadMap
from common.sim.sumo.towns import TownError


def read_net(net_path) -> sumolib.net.Net:
    """The net with internal lanes and pedestrian connections; a malformed file is a TownError."""
    try:
        return sumolib.net.readNet(str(net_path), withInternal=True, withPedestrianConnections=True)
    except Exception as error:  # sumolib raises whatever its SAX handler trips on (KeyError, ValueError, ...)
        raise TownError(f"cannot read SUMO net {net_path}: {type(error).__name__}: {error}") from error


def is_car_lane(lane) -> bool:
    return lane.allows("passenger") and lane.getEdge().getFunction() in ("", "internal")


def offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """The polyline moved ``offset`` metres to its left (right when negative), mitred at the joints.

    Joints where the line doubles back (SUMO shapes have centimetre zig-zags, e.g. Town04 lane 25_1)
    are dropped first: their mitre would point along the lane and fold the offset line over itself,
    and the polygon filled from such lines has a hole where it crosses.
    """
    points = _without_reversals(np.asarray(points, dtype=float))
    if len(points) < 2:
        return points.copy()
    direction = np.diff(points, axis=0)
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    vertex_normal = np.concatenate([normal[:1], normal[:-1] + normal[1:], normal[-1:]])
    vertex_normal /= np.maximum(np.linalg.norm(vertex_normal, axis=1, keepdims=True), 1e-9)
    # Mitre so the offset lines stay parallel to each segment; capped where a joint is almost a U-turn.
    cos_half = np.ones(len(points))
    cos_half[1:-1] = np.clip(np.einsum("ij,ij->i", normal[:-1], vertex_normal[1:-1]), 0.5, 1.0)
    return points + vertex_normal * (offset / cos_half)[:, None]


def _without_reversals(points: np.ndarray) -> np.ndarray:
    """The polyline without the interior vertices at which it turns by more than 90°."""
    kept = list(points[:2]) if len(points) else []
    for point in points[2:]:
        while len(kept) >= 2 and np.dot(kept[-1] - kept[-2], point - kept[-1]) < 0:
            kept.pop()
        if np.linalg.norm(point - kept[-1]) > 0:
            kept.append(point)
    return np.array(kept).reshape(-1, 2)


def lane_polygon(shape: np.ndarray, width: float) -> np.ndarray:
    left = offset_polyline(shape, width / 2)
    right = offset_polyline(shape, -width / 2)
    return np.concatenate([left, right[::-1]])


JUNCTION_CLOSE_RADIUS = 0.8
"""Gaps between a junction's internal lanes narrower than about twice this are paved over [m]."""
JUNCTION_HOLE_AREA = 25.0
"""Holes enclosed by a junction's internal lanes up to this size are paved over; larger ones are
islands (a traffic island between a slip lane and the main road) and stay off the road [m²]."""
_GAP_RESOLUTION = 0.1
"""Raster the junction gaps are found on [m/px]: finer than the 0.2 m off-road raster and the BEV."""


def junction_gaps(internal: list[np.ndarray], adjoining: list[np.ndarray]) -> list[np.ndarray]:
    """Polygons of the gaps between one junction's internal lane polygons and the ends of the lanes that
    meet it (closed slivers, small enclosed holes), found within reach of the internal lanes.

    Each gap polygon overlaps the lanes around it by a pixel, so no hairline is left between them.
    """
    points = np.concatenate(internal)
    pad = 2 * JUNCTION_CLOSE_RADIUS + 1.0
    origin = points.min(axis=0) - pad
    width, height = np.ceil((points.max(axis=0) - origin + pad) / _GAP_RESOLUTION).astype(int)
    lanes = np.zeros((height, width), np.uint8)
    shift = 3
    for polygon in internal + adjoining:  # one call per polygon: a single call would XOR overlapping ones
        fixed = np.round((polygon - origin) * ((1 << shift) / _GAP_RESOLUTION)).astype(np.int32)
        cv2.fillPoly(lanes, [fixed.reshape(-1, 1, 2)], 1, cv2.LINE_8, shift)
    radius = int(round(JUNCTION_CLOSE_RADIUS / _GAP_RESOLUTION))
    surface = cv2.morphologyEx(lanes, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2))
    contours, hierarchy = cv2.findContours(surface, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    for contour, (_, _, _, parent) in zip(contours, hierarchy[0] if hierarchy is not None else ()):
        if parent >= 0 and cv2.contourArea(contour) * _GAP_RESOLUTION**2 <= JUNCTION_HOLE_AREA:
            cv2.drawContours(surface, [contour], -1, 1, cv2.FILLED)
    gaps = surface & (1 - lanes)
    gaps = cv2.dilate(gaps, np.ones((3, 3), np.uint8)) & surface  # into the lanes, never beyond the surface
    contours, _ = cv2.findContours(gaps, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [origin + (contour.reshape(-1, 2) + 0.5) * _GAP_RESOLUTION for contour in contours if len(contour) >= 3]


def build_road_map(net: sumolib.net.Net, name: str) -> RoadMap:
    drivable: list[np.ndarray] = []
    solid: list[np.ndarray] = []
    dashed: list[np.ndarray] = []
    polygon_of: dict[str, np.ndarray] = {}
    internal: dict[str, list[np.ndarray]] = {}
    for edge in net.getEdges():
        lanes = [lane for lane in edge.getLanes() if is_car_lane(lane)]
        for lane in lanes:
            drivable.append(polygon_of.setdefault(lane.getID(), lane_polygon(np.asarray(lane.getShape()), lane.getWidth())))
            if edge.getFunction() == "internal":  # edge ":<junction>_<k>"
                internal.setdefault(edge.getID()[1:].rsplit("_", 1)[0], []).append(drivable[-1])
        if edge.getFunction() != "" or not lanes:
            continue
        for k, lane in enumerate(lanes):
            shape = np.asarray(lane.getShape())
            if k == 0:
                solid.append(offset_polyline(shape, -lane.getWidth() / 2))
            if k == len(lanes) - 1:
                solid.append(offset_polyline(shape, lane.getWidth() / 2))
            else:
                dashed.append(offset_polyline(shape, lane.getWidth() / 2))
    for junction, polygons in internal.items():
        roads = net.getNode(junction).getIncoming() + net.getNode(junction).getOutgoing() if net.hasNode(junction) else []
        adjoining = [polygon_of[lane.getID()] for edge in roads for lane in edge.getLanes() if lane.getID() in polygon_of]
        drivable.extend(junction_gaps(polygons, adjoining))
    everything = np.concatenate(drivable + solid) if drivable else np.zeros((1, 2))
    bounds = (*everything.min(axis=0).tolist(), *everything.max(axis=0).tolist())
    return RoadMap(name, tuple(drivable), tuple(solid), tuple(dashed), tuple(float(b) for b in bounds))
