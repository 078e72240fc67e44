"""Tests of common.placement: where the camera of each segment stands, its roll and the fit test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.placement import VERTICAL_COS, segment_fit, up_vectors, view_positions
from common.segments import segment_frames

CAM = CameraModel.preset("paper")
UP = np.array([0.0, 0.0, 1.0])


def _flat(xy_mm) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy_mm, dtype=float) * 1e-3
    return np.column_stack([xy, np.zeros(len(xy))]), np.tile(UP, (len(xy), 1))


def test_the_camera_stands_off_the_middle_of_the_depth_range():
    # segment 0: a flat square at z = 0; segment 1: points facing +x at x = 50 mm, 3 mm deep
    points = (
        np.array(
            [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [50, 0, 0], [53, 1, 0], [51, 2, 0]], float
        )
        * 1e-3
    )
    normals = np.array([UP] * 4 + [[1.0, 0.0, 0.0]] * 3)
    labels = np.array([0, 0, 0, 0, 1, 1, 1])
    positions = view_positions(segment_frames(points, normals, labels, 2), CAM)
    # a stand-off above the middle of the depth range, over the centre
    np.testing.assert_allclose(positions[0], [1e-3, 1e-3, CAM.standoff_m], atol=1e-12)
    assert positions[1, 0] == pytest.approx(51.5e-3 + CAM.standoff_m, abs=1e-12)


def test_horizontal_views_have_world_z_up():
    directions = np.array([[1.0, 0, 0], [0, -1.0, 0], [-0.6, 0.8, 0]])
    np.testing.assert_allclose(up_vectors(directions), np.tile([0, 0, 1.0], (3, 1)), atol=1e-15)


def test_vertical_views_have_world_y_up():
    directions = np.array([[0, 0, -1.0], [0, 0, 1.0]])
    np.testing.assert_allclose(up_vectors(directions), np.tile([0, 1.0, 0], (2, 1)), atol=1e-15)


def test_tilted_view_has_z_made_orthogonal():
    # looking 30° below the horizon along +x: up is z tilted back by 30° toward +x
    a = math.radians(30)
    up = up_vectors(np.array([[math.cos(a), 0.0, -math.sin(a)]]))[0]
    np.testing.assert_allclose(up, [math.sin(a), 0.0, math.cos(a)], atol=1e-15)


def test_the_switch_to_y_happens_at_the_vertical_threshold():
    below = math.acos(VERTICAL_COS) + 1e-6  # |d_z| just under 0.9
    above = math.acos(VERTICAL_COS) - 1e-6
    up_below = up_vectors(np.array([[math.sin(below), 0.0, -math.cos(below)]]))[0]
    up_above = up_vectors(np.array([[math.sin(above), 0.0, -math.cos(above)]]))[0]
    assert up_below[1] == pytest.approx(0.0, abs=1e-15)  # from z: in the x-z plane
    np.testing.assert_allclose(up_above, [0.0, 1.0, 0.0], atol=1e-15)  # y is already orthogonal


def test_up_is_unit_and_orthogonal_for_any_direction():
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    up = up_vectors(directions)
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(up * directions, axis=1), 0.0, atol=1e-12)
    # and the roll keeps the image upright: up never points down, for views off the vertical
    side = np.abs(directions[:, 2]) < VERTICAL_COS
    assert np.all(up[side, 2] > 0)


def test_segment_fit_on_a_plate():
    # one segment 10 mm across (fits the 11.54 mm circle), one 14 mm across (does not)
    small = [[0, 0], [10, 0], [5, 1], [5, -1]]
    large = [[100, 0], [114, 0], [107, 1], [107, -1]]
    points, normals = _flat(small + large)
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    imaged, frames = segment_fit(
        points, normals, labels, 2, CAM, max_incidence_rad=math.radians(60)
    )
    np.testing.assert_array_equal(imaged, [True] * 4 + [False, False, True, True])
    np.testing.assert_array_equal(frames.counts, [4, 4])
    # a 0.5 mm FOV margin does not reject the 10 mm segment (5 mm < 5.27 mm)
    imaged, _ = segment_fit(
        points, normals, labels, 2, CAM, max_incidence_rad=math.radians(60), fov_margin_m=5e-4
    )
    assert imaged[:4].all()
