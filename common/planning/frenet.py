"""The two motion models of the Frenet planner (paper §III-C): s(t) quadratic, d(t) quintic.

Each is a pure function of its boundary conditions. The scalar forms (``longitudinal_state``,
``quintic_state``) are what the planner calls per sample; ``longitudinal_profile`` is the array form.
"""

from __future__ import annotations

import numpy as np


def longitudinal_state(s0: float, s0_dot: float, accel_lon: float, t: float) -> tuple[float, float]:
    """(s, ṡ) at time t of s(t) = s0 + ṡ0·t + ½·a_lon·t², without reversing.

    The speed is clamped at 0 and s is the integral of the clamped speed, so s never decreases: a
    braking profile stops and holds its position. This deviates from the paper's literal
    s(t) = max(s(t), 0), which would still let a decelerating profile roll backwards (DESIGN.md §2).
    """
    # Plain comparisons instead of min/max: this runs for every trajectory sample.
    speed = s0_dot + accel_lon * t
    if speed < 0.0:
        speed = 0.0
    if accel_lon == 0.0:
        return s0 + speed * t, speed
    zero_crossing = -s0_dot / accel_lon
    if accel_lon > 0.0:  # moves from when the speed turns positive (at once if it already is)
        start = 0.0 if zero_crossing < 0.0 else (zero_crossing if zero_crossing < t else t)
        return s0 + s0_dot * (t - start) + 0.5 * accel_lon * (t * t - start * start), speed
    end = 0.0 if zero_crossing < 0.0 else (zero_crossing if zero_crossing < t else t)  # braking: until it stops
    return s0 + s0_dot * end + 0.5 * accel_lon * end * end, speed


def longitudinal_profile(s0: float, s0_dot: float, accel_lon: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``longitudinal_state`` at each of the times t [s]: arrays (s [m], ṡ [m/s])."""
    states = [longitudinal_state(s0, s0_dot, accel_lon, float(time)) for time in np.ravel(t)]
    s, s_dot = np.array(states, dtype=float).reshape(-1, 2).T
    shape = np.shape(t)
    return s.reshape(shape), s_dot.reshape(shape)


def quintic_coefficients(
    start: tuple[float, float, float], end: tuple[float, float, float], horizon: float
) -> tuple[float, float, float, float, float, float]:
    """Coefficients c0..c5 of d(t) = Σ c_k t^k from (d, ḋ, d̈) at t = 0 to (d, ḋ, d̈) at t = horizon.

    The closed-form inverse of the paper's 6×6 boundary-condition matrix (eq. for c0..c5).
    """
    if not horizon > 0:
        raise ValueError(f"quintic horizon must be positive seconds, got {horizon}")
    d0, d0_dot, d0_ddot = start
    d_f, d_f_dot, d_f_ddot = end
    T = horizon
    # What the first three terms alone leave undone at t = T, in position, velocity and acceleration.
    gap = d_f - (d0 + d0_dot * T + 0.5 * d0_ddot * T * T)
    gap_dot = d_f_dot - (d0_dot + d0_ddot * T)
    gap_ddot = d_f_ddot - d0_ddot
    return (
        d0,
        d0_dot,
        0.5 * d0_ddot,
        (10.0 * gap - 4.0 * gap_dot * T + 0.5 * gap_ddot * T * T) / T**3,
        (-15.0 * gap + 7.0 * gap_dot * T - gap_ddot * T * T) / T**4,
        (6.0 * gap - 3.0 * gap_dot * T + 0.5 * gap_ddot * T * T) / T**5,
    )


def quintic_state(coefficients: tuple[float, ...], t):
    """(d, ḋ, d̈) of the quintic at time t; t may be a float or a numpy array."""
    c0, c1, c2, c3, c4, c5 = coefficients
    d = ((((c5 * t + c4) * t + c3) * t + c2) * t + c1) * t + c0
    d_dot = (((5.0 * c5 * t + 4.0 * c4) * t + 3.0 * c3) * t + 2.0 * c2) * t + c1
    d_ddot = ((20.0 * c5 * t + 12.0 * c4) * t + 6.0 * c3) * t + 2.0 * c2
    return d, d_dot, d_ddot
