"""Polylines: length, cutting, resampling, projection, and a smooth curve through a polyline that samples
one (corners kept, chords replaced by cubic arcs). Plain numpy, shared by the route planner (sim) and the
planner's reference line (planning).

Lane shapes are polylines: netconvert samples OpenDRIVE arcs every 2 m, junction lanes with a few
points. Driven or fitted as they are, a curve becomes a polygon whose curvature is zero along the
chords and spikes at the corners: a spline through 1 m points on a 20 m-radius arc sampled every 2 m
swings between -0.08 and 0.18 1/m instead of 0.05, and through sparser points much more. Routes
(``routes.LaneGraph.route``) and the planner's reference line (``planning.reference_path``) both
go through ``smooth``/``through_vertices`` instead.
"""

from __future__ import annotations

import math

import numpy as np


def smooth(points: np.ndarray, spacing: float, min_gap: float | None = None) -> np.ndarray:
    """Points about ``spacing`` apart on a smooth curve through the polyline's corners.

    Points closer than ``min_gap`` (default spacing / 2) to the previous kept one are dropped first
    (the last one is kept), and so are corners where the line doubles back (centimetre zig-zags of
    SUMO shapes). A corner is rounded over the chords beside it, so ``min_gap`` is also the shortest
    stretch a kink is smoothed over: SUMO joins a junction lane to its road with kinks of 20° and
    more a few decimetres long.
    """
    min_gap = 0.5 * spacing if min_gap is None else min_gap
    kept = [np.asarray(points[0], dtype=float)]
    for point in np.asarray(points, dtype=float)[1:]:
        if math.dist(point, kept[-1]) >= min_gap:
            while len(kept) >= 2 and np.dot(kept[-1] - kept[-2], point - kept[-1]) < 0:
                kept.pop()
            kept.append(point)
    if len(kept) < 2:
        return np.asarray(points, dtype=float)[[0, -1]]
    kept[-1] = np.asarray(points[-1], dtype=float)  # the end is the end, however close
    return through_vertices(vertices(np.array(kept)), spacing)


def vertices(points: np.ndarray) -> np.ndarray:
    """The corners of the polyline the points sample: points along straight runs are dropped.

    Route points are polylines resampled every metre, so a corner usually falls between two points:
    where two straight runs (three or more collinear points each) are joined by one step cutting the
    corner, the corner is where their lines cross. Points outside straight runs are kept as they are.
    """
    n = len(points)
    if n < 3:
        return points
    step = np.diff(points, axis=0)
    step = step / np.linalg.norm(step, axis=1, keepdims=True)
    cross = np.abs(step[:-1, 0] * step[1:, 1] - step[:-1, 1] * step[1:, 0])
    inner = np.concatenate([[False], (cross < 1e-7) & (np.einsum("ij,ij->i", step[:-1], step[1:]) > 0), [False]])
    # Runs: [first, last] point indices of maximal chains whose interior points are collinear.
    runs, k = [], 0
    while k < n - 1:
        last = k + 1
        while last < n - 1 and inner[last]:
            last += 1
        runs.append((k, last))
        k = last
    straight = [last - first >= 2 for first, last in runs]
    out = [points[0]]
    k = 0
    while k < len(runs) - 1:
        # Two straight runs joined by a single step that cuts the corner: the corner is their crossing.
        if straight[k] and not straight[k + 1] and k + 2 < len(runs) and straight[k + 2] \
                and runs[k + 1][1] - runs[k + 1][0] == 1:
            (a0, _), (b0, _) = runs[k], runs[k + 2]
            corner = _crossing(points[a0], step[a0], points[b0], step[b0])
            if corner is not None:
                out.append(corner)
                k += 2
                continue
        out.append(points[runs[k][1]])
        k += 1
    out.append(points[-1])
    kept = [out[0]]
    for point in out[1:]:
        if math.dist(point, kept[-1]) > 1e-9:
            kept.append(point)
    return np.array(kept)


def _crossing(a: np.ndarray, u: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """Where the lines a + t·u and b + r·v cross, if they do between a and b's reach."""
    det = u[0] * -v[1] - u[1] * -v[0]
    if abs(det) < 1e-6:
        return None
    t = ((b[0] - a[0]) * -v[1] - (b[1] - a[1]) * -v[0]) / det
    corner = a + t * u
    reach = math.dist(a, b)
    return corner if 0.0 <= t and math.dist(corner, b) <= 4.0 * reach + 1e-9 and t <= 4.0 * reach + 1e-9 else None


def through_vertices(vertices: np.ndarray, spacing: float) -> np.ndarray:
    """Points about ``spacing`` apart on a C1 curve through the vertices, each chord a cubic Hermite.

    The tangent at a vertex bisects its two chords (exact for a polyline inscribed in a circle). A
    chord more than twice as long as its neighbour is a straight road meeting a curve: it is first cut
    where the neighbour's length from the corner begins, so it stays straight up to there and only
    the corner is rounded, over the reach of the chords that sample it.
    """
    lengths = np.linalg.norm(np.diff(vertices, axis=0), axis=1)
    before = np.concatenate([[np.inf], lengths[:-1]])
    after = np.concatenate([lengths[1:], [np.inf]])
    half = 0.5 * spacing
    first = np.where((lengths > 2.0 * before) & (before >= half) & (before <= lengths - half), before, np.nan)
    second = np.where((lengths > 2.0 * after) & (lengths - after >= half) & (after >= half), lengths - after, np.nan)
    close = np.isfinite(first) & np.isfinite(second) & (second - first < half)
    first = np.where(close, 0.5 * (first + second), first)
    second = np.where(close, np.nan, second)
    # Per chord: the cut points (where there are any), then its end; rows of NaN are dropped.
    start, direction = vertices[:-1], np.diff(vertices, axis=0) / lengths[:, None]
    rows = np.stack([start + first[:, None] * direction, start + second[:, None] * direction, vertices[1:]], axis=1)
    rows = rows.reshape(-1, 2)
    vertices = np.concatenate([vertices[:1], rows[np.isfinite(rows[:, 0])]])

    chords = np.diff(vertices, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    units = chords / lengths[:, None]
    tangents = np.empty_like(vertices)
    bisector = units[:-1] + units[1:]
    norm = np.linalg.norm(bisector, axis=1, keepdims=True)
    tangents[1:-1] = np.where(norm > 1e-6, bisector / np.maximum(norm, 1e-12), units[:-1])
    # At the ends, the tangent mirrored about the end chord (exact on a circle).
    tangents[0] = 2.0 * units[0] * (units[0] @ tangents[1]) - tangents[1] if len(units) > 1 else units[0]
    tangents[-1] = 2.0 * units[-1] * (units[-1] @ tangents[-2]) - tangents[-2] if len(units) > 1 else units[-1]
    counts = np.maximum(np.ceil(lengths / spacing).astype(int), 1)
    chord = np.repeat(np.arange(len(lengths)), counts)
    t = ((np.arange(len(chord)) - np.repeat(np.cumsum(counts) - counts, counts) + 1) / counts[chord])[:, None]
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    scale = lengths[chord][:, None]
    samples = (h00 * vertices[chord] + h10 * scale * tangents[chord] + h01 * vertices[chord + 1]
               + h11 * scale * tangents[chord + 1])
    return np.concatenate([vertices[:1], samples])


# --- polyline helpers ---------------------------------------------------------------------------

def polyline_length(points: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def arc_length(points: np.ndarray) -> np.ndarray:
    """(N,) distance along the polyline from its first point to each point."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def nearest_on_segments(start: np.ndarray, segment: np.ndarray, point: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each segment from ``start`` (K, 2) along ``segment`` (K, 2), the point on it nearest to ``point``:
    how far along the segment it lies as a fraction ``t`` in [0, 1], the segment's squared length
    (at least 1e-12, so a zero-length segment divides safely) and the distance to ``point``; each (K,)."""
    squared = np.maximum(np.einsum("ij,ij->i", segment, segment), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", point - start, segment) / squared, 0.0, 1.0)
    distance = np.linalg.norm(start + t[:, None] * segment - point, axis=1)
    return t, squared, distance


def point_at(points: np.ndarray, s: float) -> np.ndarray:
    along = arc_length(points)
    return np.array([np.interp(s, along, points[:, 0]), np.interp(s, along, points[:, 1])])


def project(points: np.ndarray, point: np.ndarray) -> float:
    """Arc length of the point of the polyline nearest to ``point``."""
    t, squared, distance = nearest_on_segments(points[:-1], np.diff(points, axis=0), point)
    k = int(np.argmin(distance))
    return float(np.sum(np.sqrt(squared[:k])) + t[k] * math.sqrt(squared[k]))


def cut(points: np.ndarray, start: float, end: float) -> np.ndarray:
    """The part of a polyline between arc lengths ``start`` and ``end``."""
    along = arc_length(points)
    inner = points[(along > start) & (along < end)]
    return np.concatenate([point_at(points, start)[None], inner, point_at(points, end)[None]])


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    along = arc_length(points)
    keep = np.concatenate([[True], np.diff(along) > 1e-9])
    points, along = points[keep], along[keep]
    count = max(int(math.ceil(along[-1] / spacing)), 1)
    s = np.linspace(0.0, along[-1], count + 1)
    return np.stack([np.interp(s, along, points[:, 0]), np.interp(s, along, points[:, 1])], axis=1)
