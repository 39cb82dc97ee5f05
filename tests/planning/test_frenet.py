"""Closed-form checks of the longitudinal profile and the lateral quintic (paper §III-C)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.planning import longitudinal_profile, quintic_coefficients, quintic_state

finite = st.floats(-10.0, 10.0, allow_nan=False)


def test_constant_acceleration_profile() -> None:
    t = np.array([0.0, 0.5, 1.0])
    s, s_dot = longitudinal_profile(2.0, 4.0, 1.0, t)
    np.testing.assert_allclose(s, [2.0, 4.125, 6.5])
    np.testing.assert_allclose(s_dot, [4.0, 4.5, 5.0])


def test_braking_stops_and_holds_position() -> None:
    # ṡ0 = 2, a = −4: stops at t = 0.5 after 2·0.5 − 2·0.25 = 0.5 m, then stays.
    t = np.linspace(0.0, 1.0, 11)
    s, s_dot = longitudinal_profile(10.0, 2.0, -4.0, t)
    np.testing.assert_allclose(s[5:], 10.5)
    np.testing.assert_allclose(s_dot[5:], 0.0)
    assert np.all(np.diff(s) >= 0) and np.all(s_dot >= 0)


def test_standing_still_with_braking_does_not_move() -> None:
    s, s_dot = longitudinal_profile(3.0, 0.0, -3.2, np.linspace(0, 1, 11))
    np.testing.assert_array_equal(s, 3.0)
    np.testing.assert_array_equal(s_dot, 0.0)


def test_backward_initial_speed_waits_until_the_speed_turns_positive() -> None:
    # ṡ0 = −1, a = 2: speed is 0 until t = 0.5, then s = (t − 0.5)² .
    s, s_dot = longitudinal_profile(0.0, -1.0, 2.0, np.array([0.25, 0.5, 1.0]))
    np.testing.assert_allclose(s, [0.0, 0.0, 0.25])
    np.testing.assert_allclose(s_dot, [0.0, 0.0, 1.0])


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(0, 20), st.floats(-3.2, 3.5))
def test_profile_never_reverses(s0: float, s0_dot: float, accel_lon: float) -> None:
    s, s_dot = longitudinal_profile(s0, s0_dot, accel_lon, np.linspace(0.0, 1.0, 11))
    assert np.all(np.diff(s) >= -1e-12) and np.all(s_dot >= 0.0)


@settings(max_examples=100, deadline=None)
@given(st.floats(-5, 5), st.floats(-3, 20), st.floats(-3.2, 3.5))
def test_closed_form_profile_equals_integrating_the_clamped_speed(s0, s0_dot, accel_lon) -> None:
    fine = np.linspace(0.0, 1.0, 20001)
    speed = np.maximum(s0_dot + accel_lon * fine, 0.0)
    integral = s0 + np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
    s, s_dot = longitudinal_profile(s0, s0_dot, accel_lon, fine[::2000])
    np.testing.assert_allclose(s, integral[::2000], atol=1e-6)
    np.testing.assert_allclose(s_dot, speed[::2000], atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite, finite, finite, finite, st.floats(0.2, 5.0))
def test_quintic_meets_all_six_boundary_conditions(d0, v0, a0, d_f, v_f, a_f, horizon) -> None:
    coefficients = quintic_coefficients((d0, v0, a0), (d_f, v_f, a_f), horizon)
    assert quintic_state(coefficients, 0.0) == pytest.approx((d0, v0, a0), abs=1e-9)
    end = quintic_state(coefficients, horizon)
    assert end == pytest.approx((d_f, v_f, a_f), abs=1e-9 * max(1.0, horizon**-2))


def test_quintic_matches_the_papers_matrix_inverse() -> None:
    T = 1.0
    matrix = np.array([
        [1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
        [1, T, T**2, T**3, T**4, T**5], [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
        [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
    ])
    boundary = np.array([0.3, -0.5, 0.2, 1.5, 3.0, 3.0])
    expected = np.linalg.solve(matrix, boundary)
    np.testing.assert_allclose(quintic_coefficients(tuple(boundary[:3]), tuple(boundary[3:]), T), expected, atol=1e-12)


def test_rest_to_rest_quintic_is_the_minimum_jerk_shape() -> None:
    # From (0, 0, 0) to (1, 0, 0) in T = 1: d = 10t³ − 15t⁴ + 6t⁵; halfway at t = 0.5.
    coefficients = quintic_coefficients((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0)
    assert coefficients == pytest.approx((0, 0, 0, 10, -15, 6))
    assert quintic_state(coefficients, 0.5)[0] == pytest.approx(0.5)


def test_quintic_rejects_a_non_positive_horizon() -> None:
    with pytest.raises(ValueError, match="horizon"):
        quintic_coefficients((0, 0, 0), (1, 0, 0), 0.0)
