"""The KF of paper §III-D, one hand-worked case per branch (T = 1 s, |d̈_max| = 3 m/s²)."""

from __future__ import annotations

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from common.planning import feasibility_check


def test_inside_reach_arrives_at_rest_on_the_offset() -> None:
    # Δd = 1, Δd_max = 0.5·1 + 1.5 = 2 ≥ 1.
    assert feasibility_check(0.0, 0.5, 1.0) == (1.0, 0.0, 0.0)


def test_beyond_reach_to_the_left_goes_as_far_as_the_limit() -> None:
    # Δd = 3.5, d̈_max = +3, Δd_max = 0 + 1.5 = 1.5 < 3.5 → (1.5, 3, 3).
    assert feasibility_check(0.0, 0.0, 3.5) == pytest.approx((1.5, 3.0, 3.0))


def test_beyond_reach_to_the_right_uses_the_negative_limit() -> None:
    # d0 = 1, Δd = −3.5, d̈_max = −3, Δd_max = 0.2 − 1.5 = −1.3 → (−0.3, 0.2 − 3, −3).
    assert feasibility_check(1.0, 0.2, -2.5) == pytest.approx((-0.3, -2.8, -3.0))


@given(st.floats(-5.0, 5.0), st.floats(-10.0, 10.0))
@example(0.0, -1.5)  # Δd_max = 0 exactly: a "≤" in place of the paper's "<" would clip here
def test_a_command_at_the_current_offset_is_always_within_reach(d0: float, d0_dot: float) -> None:
    # Δd = 0: |Δd_max| ≥ 0 whatever its sign, so the car is asked to settle where it is. (This is also
    # why the paper's sign(0) = +1 convention cannot be observed: no Δd_max fails the test at Δd = 0.)
    assert feasibility_check(d0, d0_dot, d0) == (d0, 0.0, 0.0)


def test_moving_away_from_the_target_slowly_is_out_of_reach() -> None:
    # d0 = 0, ḋ0 = −2 (away), Δd = 1: Δd_max = −2 + 1.5 = −0.5, |−0.5| < 1 → (−0.5, 1, 3).
    assert feasibility_check(0.0, -2.0, 1.0) == pytest.approx((-0.5, 1.0, 3.0))


def test_moving_away_fast_passes_the_magnitude_test_as_in_the_paper() -> None:
    # ḋ0 = −5: Δd_max = −5 + 1.5 = −3.5, |−3.5| ≥ 1 → "reachable", terminal (1, 0, 0).
    assert feasibility_check(0.0, -5.0, 1.0) == (1.0, 0.0, 0.0)


def test_horizon_and_limit_are_parameters() -> None:
    # T = 2, limit 1: Δd_max = 0.5·1·4 = 2 < 3 → (2, 2, 1).
    assert feasibility_check(0.0, 0.0, 3.0, horizon=2.0, lat_acc_max=1.0) == pytest.approx((2.0, 2.0, 1.0))
