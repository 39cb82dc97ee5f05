"""The reference line r(s) of the Frenet planner and the conversions between world and Frenet states.

Paper §III-C, "Reference Path Construction" and "Frenet Coordinate Projection". The route waypoints are
fitted once with a cubic spline parameterised by arc length s; every control step then only projects
the ego onto it and maps planned (s, d) samples back to the world, so the per-step work is a bisection
in the knot table plus a few cubic evaluations in plain floats (no scipy, no numpy on the hot path).

Robustness of the fit: duplicated or very close points are dropped first, so no near-zero-length
spline segment makes the curvature explode. The waypoints are taken as a polyline sampling the
curve: its corners are kept, a smooth C1 curve is drawn through them (``common.polyline``), and the spline is fitted to points about one
per metre along that curve; a straight stays straight up to where a curve begins. Beyond either
end the line continues straight along its end tangent.

Deviation from the paper's projection: the paper rotates the world velocity and acceleration by the
reference heading ψ. That is exact on a straight line, but on a curve it reads the centripetal
acceleration of a car driving the centre line (κ·v², 1.8 m/s² on a 20 m radius at 6 m/s) as lateral
acceleration d̈0 and the quintic then plans a drift outwards. We use the exact Frenet kinematics, which
equal the paper's rotation when κ = 0:

    ṗ = ṡ·(1 − κd)·t + ḋ·n,     p̈·n = κ(1 − κd)ṡ² + d̈,
    p̈·t = s̈(1 − κd) − κ′d·ṡ² − 2κ·ṡ·ḋ          (t, n: unit tangent and left normal at s).
"""

from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import numpy as np
from scipy.interpolate import CubicSpline

from common.polyline import through_vertices, vertices
from common.vehicle import EgoState

_MIN_SCALE = 0.05
"""Floor of 1 − κd: beyond the reference's centre of curvature the Frenet frame is singular."""


class FrenetState(NamedTuple):
    """A state in the Frenet frame of a reference path (paper: s0, ṡ0, s̈0, d0, ḋ0, d̈0)."""

    s: float
    """Arc length of the nearest reference point [m]."""
    d: float
    """Signed lateral offset, left of the reference + [m]."""
    s_dot: float
    """[m/s]."""
    d_dot: float
    """[m/s]."""
    s_ddot: float
    """[m/s²]."""
    d_ddot: float
    """[m/s²]."""


class WorldState(NamedTuple):
    """A point moving in the world, as the planner's trajectory samples it."""

    x: float
    """[m]."""
    y: float
    """[m]."""
    yaw: float
    """Direction of motion; the reference heading where the point does not move [rad]."""
    speed: float
    """[m/s]."""
    curvature: float
    """Curvature of the point's path, left turn + [1/m]."""


# NamedTuple's generated __new__ runs Python code; building through tuple.__new__ halves the cost
# of the states made for every trajectory sample.
_new_tuple = tuple.__new__


class ReferencePath:
    """A cubic spline r(s) through route waypoints, parameterised by arc length; build with from_points."""

    def __init__(self, knots: np.ndarray, coefficients: np.ndarray) -> None:
        """Use ``from_points``; this takes the spline's knots (K,) and its (K−1, 8) cubic coefficients."""
        self._knots = knots.tolist()
        self._segment_starts = self._knots[:-1]  # bisect here lands on a segment for any s in [0, length]
        self._coefficients = [tuple(row) for row in coefficients.tolist()]
        self.length = float(knots[-1])
        """Arc length from the first to the last waypoint [m]."""
        # Samples at the knots, for the coarse nearest-point search and for drawing the line.
        self.s_samples = knots
        self.xy_samples = np.array([[c[3], c[7]] for c in self._coefficients] + [self._end_point()])
        self._knot_x = self.xy_samples[:, 0].tolist()
        self._knot_y = self.xy_samples[:, 1].tolist()
        self._start = self._tangent_extension(0.0)
        self._end = self._tangent_extension(self.length)

    @classmethod
    def from_points(cls, points: np.ndarray, spacing: float = 1.0) -> ReferencePath:
        """Fit the reference line through ``points`` (N, 2) [m], about ``spacing`` metres apart.

        Points closer than spacing / 2 to the previous kept one are dropped (the last point is always
        kept); points along a straight run between two others carry no shape and are dropped too;
        the line then follows a smooth curve through what is left.

        Raises ValueError when the points are not an (N, 2) array of finite numbers or contain fewer
        than 2 distinct points.
        """
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f"reference points must be an (N, 2) array, got shape {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError("reference points contain NaN or infinite coordinates")
        if not (math.isfinite(spacing) and spacing > 0):
            raise ValueError(f"reference spacing must be a positive number of metres, got {spacing}")
        if len(points) < 2 or np.ptp(points, axis=0).max() < 1e-6:
            raise ValueError(
                f"a reference path needs at least 2 distinct points, got {len(points)} point(s) "
                f"{'all at ' + str(tuple(points[0].tolist())) if len(points) else ''}"
            )
        resampled = _even_out(points, spacing)
        chord_knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(resampled, axis=0).T))])

        # Fit by chord length, then refit with the chord spline's true arc lengths as the parameter.
        spline = CubicSpline(chord_knots, resampled, bc_type="not-a-knot")
        nodes, weights = np.polynomial.legendre.leggauss(5)
        widths = np.diff(chord_knots)
        mids = chord_knots[:-1] + 0.5 * widths
        velocity = spline(mids[:, None] + 0.5 * widths[:, None] * nodes[None, :], 1)
        segment_lengths = 0.5 * widths * (np.hypot(velocity[..., 0], velocity[..., 1]) @ weights)
        knots = np.concatenate([[0.0], np.cumsum(segment_lengths)])
        spline = CubicSpline(knots, resampled, bc_type="not-a-knot")
        # spline.c is (4, K−1, 2): cubic to constant term of each segment, per coordinate.
        coefficients = np.concatenate([spline.c[:, :, 0].T, spline.c[:, :, 1].T], axis=1)
        return cls(knots, coefficients)

    # --- evaluation of r(s) and its derivatives ---------------------------------------------------

    def _derivatives(self, s: float) -> tuple[float, float, float, float, float, float]:
        """x, y and their first two derivatives by s, straight beyond the ends."""
        if s < 0.0 or s > self.length:
            x0, y0, tx, ty, s0 = self._start if s < 0.0 else self._end
            return x0 + tx * (s - s0), y0 + ty * (s - s0), tx, ty, 0.0, 0.0
        index = bisect.bisect_right(self._segment_starts, s) - 1
        u = s - self._knots[index]
        a3, a2, a1, a0, b3, b2, b1, b0 = self._coefficients[index]
        return (
            ((a3 * u + a2) * u + a1) * u + a0,
            ((b3 * u + b2) * u + b1) * u + b0,
            (3.0 * a3 * u + 2.0 * a2) * u + a1,
            (3.0 * b3 * u + 2.0 * b2) * u + b1,
            6.0 * a3 * u + 2.0 * a2,
            6.0 * b3 * u + 2.0 * b2,
        )

    def _end_point(self) -> list[float]:
        a3, a2, a1, a0, b3, b2, b1, b0 = self._coefficients[-1]
        u = self.length - self._knots[-2]
        return [((a3 * u + a2) * u + a1) * u + a0, ((b3 * u + b2) * u + b1) * u + b0]

    def _tangent_extension(self, s: float) -> tuple[float, float, float, float, float]:
        x, y, dx, dy = self._derivatives(s)[:4]
        norm = math.hypot(dx, dy)
        return x, y, dx / norm, dy / norm, s

    def _frame(self, s: float) -> tuple[float, float, float, float, float, float, float, float]:
        """x, y, unit tangent (tx, ty), speed of the parameter g = |r′|, its derivative g′, κ and κ′ = dκ/ds."""
        if s < 0.0 or s > self.length:
            x0, y0, tx, ty, s0 = self._start if s < 0.0 else self._end
            return x0 + tx * (s - s0), y0 + ty * (s - s0), tx, ty, 1.0, 0.0, 0.0, 0.0
        # The cubic evaluation of _derivatives, inlined: this runs for every trajectory sample.
        index = bisect.bisect_right(self._segment_starts, s) - 1
        u = s - self._knots[index]
        a3, a2, a1, a0, b3, b2, b1, b0 = self._coefficients[index]
        dx = (3.0 * a3 * u + 2.0 * a2) * u + a1
        dy = (3.0 * b3 * u + 2.0 * b2) * u + b1
        ddx = 6.0 * a3 * u + 2.0 * a2
        ddy = 6.0 * b3 * u + 2.0 * b2
        g = math.sqrt(dx * dx + dy * dy)
        cross = dx * ddy - dy * ddx
        g_dot = (dx * ddx + dy * ddy) / g
        g3 = g * g * g
        kappa = cross / g3
        kappa_dot = (6.0 * (dx * b3 - dy * a3) - 3.0 * cross * g_dot / g) / g3
        return (((a3 * u + a2) * u + a1) * u + a0, ((b3 * u + b2) * u + b1) * u + b0,
                dx / g, dy / g, g, g_dot, kappa, kappa_dot)

    def pose(self, s: float) -> WorldState:
        """The reference point at arc length s: position, heading, curvature (speed 0)."""
        x, y, tx, ty, _, _, kappa, _ = self._frame(s)
        return WorldState(x, y, math.atan2(ty, tx), 0.0, kappa)

    # --- projection -------------------------------------------------------------------------------

    def project(self, x: float, y: float, s_hint: float | None = None, window: float = 15.0) -> float:
        """Arc length of the reference point nearest to (x, y); beyond an end, along the end tangent.

        With ``s_hint`` (e.g. the previous step's s) the search walks from the knot at the hint to the
        nearest knot downhill, which is fast on long routes and keeps a route that passes near itself
        from jumping to its other branch; the whole line is searched when the walk leaves ``window``
        metres around the hint.
        """
        knots = self._knots
        last = len(knots) - 1
        if s_hint is None:
            index = self._nearest_knot(x, y)
        else:
            xs, ys = self._knot_x, self._knot_y
            index = min(max(bisect.bisect_left(knots, s_hint), 0), last)
            distance = (xs[index] - x) ** 2 + (ys[index] - y) ** 2
            for direction in (1, -1):
                while 0 <= index + direction <= last:
                    candidate = (xs[index + direction] - x) ** 2 + (ys[index + direction] - y) ** 2
                    if candidate >= distance:
                        break
                    index, distance = index + direction, candidate
            if abs(knots[index] - s_hint) > window:
                index = self._nearest_knot(x, y)

        # Newton on (r(s) − p)·r′(s) = 0, kept within the knots either side of the nearest one, from
        # the projection onto the chord to the neighbouring knot on the point's side.
        s_low = knots[index - 1] if index > 0 else -math.inf
        s_high = knots[index + 1] if index < last else math.inf
        xs, ys = self._knot_x, self._knot_y
        neighbour = index + 1 if index < last else index - 1
        chord_x, chord_y = xs[neighbour] - xs[index], ys[neighbour] - ys[index]
        along = ((x - xs[index]) * chord_x + (y - ys[index]) * chord_y) / (chord_x * chord_x + chord_y * chord_y)
        if along < 0.0 and index > 0 and neighbour > index:
            neighbour = index - 1
            chord_x, chord_y = xs[neighbour] - xs[index], ys[neighbour] - ys[index]
            along = ((x - xs[index]) * chord_x + (y - ys[index]) * chord_y) / (chord_x**2 + chord_y**2)
        s = knots[index] + max(along, 0.0) * (knots[neighbour] - knots[index])
        for _ in range(8):
            rx, ry, dx, dy, ddx, ddy = self._derivatives(s)
            ex, ey = rx - x, ry - y
            slope = ex * dx + ey * dy
            curvature_term = dx * dx + dy * dy + ex * ddx + ey * ddy
            if curvature_term <= 0.1 * (dx * dx + dy * dy):
                curvature_term = dx * dx + dy * dy  # near the centre of curvature: a Gauss–Newton step
            step = -slope / curvature_term
            s = min(max(s + step, s_low), s_high)
            if abs(step) < 1e-10:
                break
        return s

    def _nearest_knot(self, x: float, y: float) -> int:
        offsets = self.xy_samples - (x, y)
        return int(np.argmin(np.einsum("ij,ij->i", offsets, offsets)))

    # --- world ⇄ Frenet ---------------------------------------------------------------------------

    def to_frenet(
        self, x: float, y: float, vx: float = 0.0, vy: float = 0.0, ax: float = 0.0, ay: float = 0.0,
        s_hint: float | None = None,
    ) -> FrenetState:
        """Frenet state of a point with world position, velocity (vx, vy) and acceleration (ax, ay)."""
        s = self.project(x, y, s_hint)
        rx, ry, tx, ty, g, g_dot, kappa, kappa_dot = self._frame(s)
        d = (y - ry) * tx - (x - rx) * ty
        scale = max(1.0 - kappa * d, _MIN_SCALE)
        # s is the spline parameter; g = |dr/ds| is 1 up to the fit's accuracy but kept for exactness.
        stretch = g * scale
        s_dot = (vx * tx + vy * ty) / stretch
        d_dot = vy * tx - vx * ty
        accel_tangent = ax * tx + ay * ty
        accel_normal = ay * tx - ax * ty
        stretch_rate = g_dot * scale - g * kappa_dot * d  # d(g(1 − κd))/ds at fixed d
        d_ddot = accel_normal - kappa * g * stretch * s_dot * s_dot
        s_ddot = (accel_tangent - stretch_rate * s_dot * s_dot + 2.0 * g * kappa * s_dot * d_dot) / stretch
        return FrenetState(s, d, s_dot, d_dot, s_ddot, d_ddot)

    def frenet_state(self, ego: EgoState, s_hint: float | None = None) -> FrenetState:
        """Frenet state of the ego's box centre (paper's s0, d0, ṡ0, ḋ0, s̈0, d̈0)."""
        cos_yaw, sin_yaw = math.cos(ego.yaw), math.sin(ego.yaw)
        return self.to_frenet(
            ego.x, ego.y,
            ego.speed * cos_yaw - ego.lateral_speed * sin_yaw,
            ego.speed * sin_yaw + ego.lateral_speed * cos_yaw,
            ego.accel * cos_yaw - ego.lateral_accel * sin_yaw,
            ego.accel * sin_yaw + ego.lateral_accel * cos_yaw,
            s_hint,
        )

    def to_world(
        self, s: float, d: float, s_dot: float = 0.0, d_dot: float = 0.0, s_ddot: float = 0.0,
        d_ddot: float = 0.0,
    ) -> WorldState:
        """World position, direction of motion, speed and path curvature of a Frenet state."""
        rx, ry, tx, ty, g, g_dot, kappa, kappa_dot = self._frame(s)
        x, y = rx - d * ty, ry + d * tx
        scale = 1.0 - kappa * d
        if scale < _MIN_SCALE:
            scale = _MIN_SCALE
        stretch = g * scale
        velocity_tangent = s_dot * stretch
        speed = math.hypot(velocity_tangent, d_dot)
        if speed < 1e-6:
            return _new_tuple(WorldState, (x, y, math.atan2(ty, tx), 0.0, kappa / scale))
        stretch_rate = g_dot * scale - g * kappa_dot * d
        accel_tangent = s_ddot * stretch + stretch_rate * s_dot * s_dot - 2.0 * g * kappa * s_dot * d_dot
        accel_normal = kappa * g * stretch * s_dot * s_dot + d_ddot
        # Path curvature (v × a)/|v|³ in the (t, n) frame; at a crawl the offset line's own curvature.
        if speed > 0.1:
            curvature = (velocity_tangent * accel_normal - d_dot * accel_tangent) / (speed * speed * speed)
        else:
            curvature = kappa / scale
        # Direction of motion: the velocity velocity_tangent·t + ḋ·n in world axes.
        yaw = math.atan2(velocity_tangent * ty + d_dot * tx, velocity_tangent * tx - d_dot * ty)
        return _new_tuple(WorldState, (x, y, yaw, speed, curvature))


def _even_out(points: np.ndarray, spacing: float) -> np.ndarray:
    """The waypoints with those closer than spacing/2 dropped, then points about ``spacing`` apart
    along a smooth curve through the corners of what is left (``common.polyline``)."""
    kept = [points[0]]
    for point in points[1:]:
        if math.dist(point, kept[-1]) >= 0.5 * spacing:
            kept.append(point)
    if kept[-1] is not points[-1]:
        # The last point is the route's end: it replaces the kept point too close to it.
        kept[max(len(kept) - 1, 1):] = [points[-1]]
    kept = np.array(kept)
    if len(kept) < 2 or np.min(np.hypot(*np.diff(kept, axis=0).T)) < 1e-6:
        raise ValueError(
            "a reference path needs at least 2 distinct points; these points all lie within "
            f"{spacing / 2} m of {tuple(kept[0].tolist())}"
        )
    return through_vertices(vertices(kept), spacing)
