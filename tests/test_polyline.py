"""The polyline helpers the route planner, the route tracker and the lane graph share."""

from __future__ import annotations

import numpy as np

from common.polyline import arc_length, nearest_on_segments, project


def test_arc_length_runs_from_zero_along_each_step():
    points = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, 6.0]])
    np.testing.assert_allclose(arc_length(points), [0.0, 5.0, 5.0, 7.0])


def test_the_nearest_point_is_clipped_to_the_segment_and_a_zero_length_segment_is_safe():
    start = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 5.0]])
    segment = np.array([[10.0, 0.0], [0.0, 10.0], [0.0, 0.0]])
    t, squared, distance = nearest_on_segments(start, segment, np.array([12.0, -1.0]))
    np.testing.assert_allclose(t, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(squared, [100.0, 100.0, 1e-12])
    np.testing.assert_allclose(distance, [np.hypot(2.0, 1.0), np.hypot(2.0, 1.0), np.hypot(7.0, 6.0)])


def test_project_gives_the_arc_length_of_the_nearest_point_on_a_bent_line():
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    assert project(points, np.array([11.0, 4.0])) == 14.0
    assert project(points, np.array([-3.0, 1.0])) == 0.0
