"""Tests of common.segments: per-segment frames and enclosing-circle centres."""

from __future__ import annotations

import math

import numpy as np

from common.segments import group_sum, segment_frames

UP = np.array([0.0, 0.0, 1.0])


def _flat(xy_mm) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy_mm, dtype=float) * 1e-3
    return np.column_stack([xy, np.zeros(len(xy))]), np.tile(UP, (len(xy), 1))


def test_group_sum():
    labels = np.array([0, 2, 0, 2, 2])
    np.testing.assert_array_equal(group_sum(np.arange(5.0), labels, 3), [2.0, 0.0, 8.0])
    values = np.arange(10.0).reshape(5, 2)
    np.testing.assert_array_equal(group_sum(values, labels, 3), [[4, 6], [0, 0], [16, 19]])


def test_frames_of_two_segments():
    # segment 0: a flat square at z = 0; segment 1: points facing +x at x = 50 mm, 3 mm deep
    points = (
        np.array(
            [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [50, 0, 0], [53, 1, 0], [51, 2, 0]], float
        )
        * 1e-3
    )
    normals = np.array([UP] * 4 + [[1.0, 0.0, 0.0]] * 3)
    labels = np.array([0, 0, 0, 0, 1, 1, 1])
    frames = segment_frames(points, normals, labels, 2)
    np.testing.assert_array_equal(frames.counts, [4, 3])
    np.testing.assert_allclose(frames.centroids, [[1e-3, 1e-3, 0], [51.333e-3, 1e-3, 0]], atol=1e-6)
    np.testing.assert_allclose(frames.axes, [[0, 0, 1], [1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(frames.depth_extent, [0.0, 3e-3], atol=1e-15)
    np.testing.assert_allclose(frames.depth_min, [0.0, (50 - 51 - 1 / 3) * 1e-3], atol=1e-15)


def test_normals_that_cancel_give_the_first_points_normal():
    points = np.array([[0.0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [1e-3, 1e-3, 0]])
    normals = np.array([[0.0, 0, 1], [1.0, 0, 0], [0, 0, -1], [0, 0, 1]])
    labels = np.array([1, 0, 1, 0])
    frames = segment_frames(points, normals, labels, 2)
    # segment 1 holds +z and -z: its axis is its first point's normal, +z
    np.testing.assert_array_equal(frames.axes[1], [0.0, 0.0, 1.0])
    assert np.all(np.isfinite(frames.axes))
    np.testing.assert_allclose(frames.axes[0], [1 / math.sqrt(2), 0, 1 / math.sqrt(2)])


def test_view_is_centred_on_the_enclosing_circle_not_the_centroid():
    # 60 points near the origin and one 10 mm away: centroid at 0.16 mm, radius 9.8 mm; the
    # least enclosing circle has centre (5, 0) mm and radius 5 mm
    rng = np.random.default_rng(0)
    cluster = rng.uniform(-0.1, 0.1, (60, 2))
    points, normals = _flat(np.vstack([cluster, [[10.0, 0.0]]]))
    frames = segment_frames(points, normals, np.zeros(len(points), np.int64), 1)
    centre = frames.centres[0]
    radius = np.linalg.norm(points - centre, axis=1).max()
    assert radius <= 1.03 * 5.01e-3
    assert np.linalg.norm(points - frames.centroids[0], axis=1).max() > 9.7e-3
    assert centre[2] == 0.0  # moved across the axis only


def test_right_triangle_enclosing_circle():
    # vertices (0,0), (4,0), (0,3) mm, with most points near the right angle: the least
    # enclosing circle is on the hypotenuse's midpoint (2, 1.5) mm, radius 2.5 mm
    rng = np.random.default_rng(1)
    crowd = rng.uniform(0.0, 0.5, (40, 2))
    points, normals = _flat(np.vstack([crowd, [[0, 0], [4, 0], [0, 3]]]))
    frames = segment_frames(points, normals, np.zeros(len(points), np.int64), 1)
    radius = np.linalg.norm(points - frames.centres[0], axis=1).max()
    assert 2.5e-3 - 1e-12 <= radius <= 1.03 * 2.5e-3
