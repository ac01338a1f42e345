"""Planar helpers of the world builder (sim.geometry2d): offsets, resampling, rectangles, by closed forms."""

import numpy as np
import pytest

from sim import geometry2d as g2

L = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # east 10 m, then north 10 m (a left turn)


def test_an_offset_polyline_keeps_its_distance_and_mitres_the_corner():
    left = g2.offset_polyline(L, 2.0)
    assert np.allclose(left[0], [0.0, 2.0]) and np.allclose(left[-1], [8.0, 10.0])
    assert np.allclose(left[1], [8.0, 2.0])  # the mitre: 2 m from both legs
    right = g2.offset_polyline(L, -1.0)
    assert np.allclose(right[1], [11.0, -1.0])


def test_a_polygon_offset_inwards_shrinks_a_square_evenly():
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])  # counter-clockwise
    assert np.allclose(g2.offset_polygon(square, 0.5), [[0.5, 0.5], [3.5, 0.5], [3.5, 3.5], [0.5, 3.5]])


def test_resampling_steps_along_the_arc_and_point_at_agrees():
    assert g2.polyline_length(L) == pytest.approx(20.0)
    pts, tan, s = g2.resample(L, 4.0, 2.0, 18.0)
    assert np.allclose(s, [2.0, 6.0, 10.0, 14.0, 18.0])
    assert np.allclose(pts, [[2, 0], [6, 0], [10, 0], [10, 4], [10, 8]]) and np.allclose(tan[-1], [0.0, 1.0])
    for si, p in zip(s, pts):
        assert np.allclose(g2.point_at(L, si)[0], p)
    assert len(g2.resample(L, 1.0, 15.0, 5.0)[0]) == 0  # an empty range


def test_an_oriented_rectangle_is_counter_clockwise_along_its_tangent():
    r = g2.oriented_rect((1.0, 1.0), (0.0, 2.0), 4.0, 2.0)  # 4 m along north, 2 m across
    assert np.allclose(r, [[2.0, -1.0], [2.0, 3.0], [0.0, 3.0], [0.0, -1.0]])
    area2 = np.sum(r[:, 0] * np.roll(r[:, 1], -1) - np.roll(r[:, 0], -1) * r[:, 1])
    assert area2 == pytest.approx(16.0)  # positive: counter-clockwise, 8 m^2
