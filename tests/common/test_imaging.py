"""Tests of common.imaging: the FOV cone, DOF band and incidence limit, on hand-computed toys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.imaging import paired_view_masks, view_masks

CAM = CameraModel.preset("paper")
R = CAM.fov_radius_m  # 5.77 mm
HALF_DOF = CAM.dof_m / 2  # 2 mm
D = CAM.standoff_m  # 280 mm
MAX_INC = math.radians(60.0)

#: A camera 280 mm above the origin, looking straight down.
ABOVE = np.array([[0.0, 0.0, D]])
DOWN = np.array([[0.0, 0.0, -1.0]])
UP = np.array([0.0, 0.0, 1.0])


def _one(point, normal=UP, **kwargs):
    """Masks of a single point seen from ABOVE, as Python bools."""
    masks = view_masks(
        ABOVE,
        DOWN,
        np.asarray([point], dtype=float),
        np.asarray([normal], dtype=float),
        CAM,
        max_incidence_rad=kwargs.pop("max_incidence_rad", MAX_INC),
        **kwargs,
    )
    return (
        bool(masks.in_fov[0, 0]),
        bool(masks.in_dof[0, 0]),
        bool(masks.facing[0, 0]),
        bool(masks.imaged[0, 0]),
    )


def _tilted(angle_rad: float) -> np.ndarray:
    """The +z normal tilted by ``angle_rad`` about the y axis."""
    return np.array([math.sin(angle_rad), 0.0, math.cos(angle_rad)])


def test_point_straight_below_at_the_focal_plane_is_imaged():
    assert _one([0.0, 0.0, 0.0]) == (True, True, True, True)


@pytest.mark.parametrize("direction", [(1, 0), (0, 1), (-1, 0), (0.6, -0.8)])
def test_fov_rim_on_the_focal_plane(direction):
    ux, uy = direction
    inside = _one([0.999 * R * ux, 0.999 * R * uy, 0.0])
    outside = _one([1.001 * R * ux, 1.001 * R * uy, 0.0])
    assert inside == (True, True, True, True)
    assert outside == (False, True, True, False)


def test_fov_cone_scales_with_depth():
    # 2 mm nearer the camera the cone is narrower by 278/280; 2 mm farther, wider by 282/280
    z_near, z_far = HALF_DOF * 0.999, -HALF_DOF * 0.999
    near_radius = R * (D - z_near) / D
    far_radius = R * (D - z_far) / D
    assert _one([0.9999 * near_radius, 0.0, z_near])[0] is True
    assert _one([1.0001 * near_radius, 0.0, z_near])[0] is False
    assert _one([1.0001 * R, 0.0, z_far])[0] is True  # beyond R, still within the far cone
    assert _one([0.9999 * far_radius, 0.0, z_far])[0] is True
    assert _one([1.0001 * far_radius, 0.0, z_far])[0] is False


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["nearer", "farther"])
def test_dof_band_is_centred_on_the_focal_plane(sign):
    assert _one([0.0, 0.0, sign * 0.999 * HALF_DOF]) == (True, True, True, True)
    assert _one([0.0, 0.0, sign * 1.001 * HALF_DOF]) == (True, False, True, False)
    assert _one([0.0, 0.0, sign * 0.05]) == (True, False, True, False)


def test_incidence_limit():
    assert _one([0.0, 0.0, 0.0], _tilted(math.radians(59.9))) == (True, True, True, True)
    assert _one([0.0, 0.0, 0.0], _tilted(math.radians(60.1))) == (True, True, False, False)
    assert _one([0.0, 0.0, 0.0], -UP) == (True, True, False, False)  # back face
    assert _one([0.0, 0.0, 0.0], _tilted(math.radians(30.0)), max_incidence_rad=0.5)[2] is False


def test_incidence_is_measured_against_the_ray_not_the_axis():
    # a point at the FOV rim sees the camera 1.18° off the axis: a normal tilted by 59.5°
    # toward the camera is at 58.3° to its ray, one tilted away at 60.7°
    x = 0.99 * R
    off_axis = math.atan2(x, D)
    assert math.degrees(off_axis) == pytest.approx(1.168, abs=1e-3)
    assert _one([x, 0.0, 0.0], _tilted(-math.radians(59.5)))[2] is True
    assert _one([x, 0.0, 0.0], _tilted(math.radians(59.5)))[2] is False


def test_point_behind_the_camera_is_not_in_the_fov():
    assert _one([0.0, 0.0, 2 * D], -UP)[0] is False
    assert _one([0.0, 0.0, D + 1e-3], -UP)[0] is False


def test_margins_shrink_the_fov_and_the_dof():
    assert _one([0.9 * R, 0.0, 0.0], fov_margin_m=0.05 * R)[0] is True
    assert _one([0.9 * R, 0.0, 0.0], fov_margin_m=0.15 * R)[0] is False
    assert _one([0.0, 0.0, 1.5e-3], dof_margin_m=0.4e-3)[1] is True
    assert _one([0.0, 0.0, 1.5e-3], dof_margin_m=0.6e-3)[1] is False
    assert _one([0.0, 0.0, 0.0], fov_margin_m=2 * R)[0] is True  # radius 0 keeps the axis


def test_view_masks_shape_is_views_by_points():
    # three views over x = 0, 10, 20 mm; points at x = 0, 10, 20, 30 mm on the focal plane
    xs = np.array([0.0, 0.01, 0.02])
    positions = np.column_stack([xs, np.zeros(3), np.full(3, D)])
    directions = np.tile(DOWN, (3, 1))
    points = np.column_stack([np.array([0.0, 0.01, 0.02, 0.03]), np.zeros((4, 2))])
    normals = np.tile(UP, (4, 1))
    masks = view_masks(positions, directions, points, normals, CAM, max_incidence_rad=MAX_INC)
    assert masks.imaged.shape == (3, 4)
    np.testing.assert_array_equal(
        masks.imaged,
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
    )


def test_paired_masks_match_the_diagonal_of_view_masks():
    rng = np.random.default_rng(3)
    n = 200
    points = rng.uniform(-1.2 * R, 1.2 * R, (n, 3)) * np.array([1.0, 1.0, 0.5])
    normals = rng.normal(size=(n, 3)) + np.array([0.0, 0.0, 2.0])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    positions = rng.normal(scale=1e-3, size=(n, 3)) + np.array([0.0, 0.0, D])
    directions = rng.normal(scale=0.02, size=(n, 3)) + DOWN
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    paired = paired_view_masks(
        positions, directions, points, normals, CAM, max_incidence_rad=MAX_INC
    )
    full = view_masks(positions, directions, points, normals, CAM, max_incidence_rad=MAX_INC)
    assert paired.imaged.shape == (n,)
    np.testing.assert_array_equal(paired.imaged, np.diagonal(full.imaged))
    np.testing.assert_array_equal(paired.in_fov, np.diagonal(full.in_fov))
    np.testing.assert_array_equal(paired.in_dof, np.diagonal(full.in_dof))
    np.testing.assert_array_equal(paired.facing, np.diagonal(full.facing))
    # the random toy exercises both outcomes of every test
    for mask in (paired.in_fov, paired.in_dof, paired.facing):
        assert 0 < mask.sum() < n


def test_masks_do_not_depend_on_where_the_scene_is():
    offset = np.array([12.0, -7.0, 3.0])
    points = np.array([[0.999 * R, 0.0, 0.0], [1.001 * R, 0.0, 0.0], [0.0, 0.0, 1.9e-3]])
    normals = np.tile(UP, (3, 1))
    here = view_masks(ABOVE, DOWN, points, normals, CAM, max_incidence_rad=MAX_INC).imaged
    there = view_masks(
        ABOVE + offset, DOWN, points + offset, normals, CAM, max_incidence_rad=MAX_INC
    ).imaged
    np.testing.assert_array_equal(here, [[True, False, True]])
    np.testing.assert_array_equal(there, here)
