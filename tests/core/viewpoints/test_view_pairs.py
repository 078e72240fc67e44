"""The compiled pair searches of the cover method against independent references: a k-d tree
for the radius search, `common.imaging.view_masks` for the pose tests, and the analytic depth
range of a cylinder for refocusing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from common.camera import CameraModel
from common.coverage import imaged_pairs
from common.imaging import view_masks
from common.raycast import RayCaster
from common.sampling import poisson_disk_sample
from core.parts import bundled_parts
from core.viewpoints.candidates import (
    Neighbourhoods,
    anchor_points,
    candidate_views,
    coverage_matrix,
    mean_normals,
    normal_spread,
    poses_at,
    refocus,
)
from core.viewpoints.view_pairs import circle_pairs, radius_pairs

CAM = CameraModel.preset("paper")
MAX_INC = math.radians(60.0)


@pytest.mark.slow
def test_radius_pairs_match_a_kd_tree_on_a_real_sample():
    sample = poisson_disk_sample(bundled_parts()["t_stiffener"].load(), 2e6, seed=0)
    centres = sample.points[::7]
    indptr, near = radius_pairs(sample.points, centres, 6e-3)
    expected = cKDTree(sample.points).query_ball_point(centres, 6e-3)
    assert indptr[-1] == sum(len(e) for e in expected)
    for i, e in enumerate(expected):
        assert near[indptr[i] : indptr[i + 1]].tolist() == sorted(e)
    empty_ptr, empty = radius_pairs(sample.points[:0], centres, 6e-3)
    assert len(empty) == 0 and empty_ptr.tolist() == [0] * (len(centres) + 1)


def test_neighbourhood_normals_match_a_brute_force_over_a_kd_tree():
    sample = poisson_disk_sample(bundled_parts()["t_stiffener"].load(), 2e6, seed=3)
    points, normals = sample.points, sample.normals
    anchors = anchor_points(points, 2e-3, seed=0)
    near = Neighbourhoods.around(points, anchors, 8e-3)
    mean, spread = (
        mean_normals(points, normals, near, 5e-3),
        normal_spread(points, normals, near, 5e-3),
    )
    for i, ball in enumerate(cKDTree(points).query_ball_point(points[anchors], 5e-3)):
        total = normals[ball].sum(axis=0)
        np.testing.assert_allclose(mean[i], total / np.linalg.norm(total), atol=1e-9)
        least = np.clip(normals[ball] @ normals[anchors[i]], -1, 1).min()
        assert spread[i] == pytest.approx(np.arccos(least), abs=1e-6)
    assert (spread > math.radians(45)).any()  # the web meets the flange: a real test
    # over a region's points only, renumbered within it
    rows = np.flatnonzero(points[:, 0] < np.median(points[:, 0]))
    part = near.restricted(rows, len(points))
    region_tree = cKDTree(points[rows])
    for i, ball in enumerate(region_tree.query_ball_point(points[near.sites], 8e-3)):
        assert part.points[part.indptr[i] : part.indptr[i + 1]].tolist() == sorted(ball)
    with pytest.raises(ValueError, match="cannot answer"):
        mean_normals(points, normals, near, 9e-3)
    with pytest.raises(ValueError, match="not built for"):
        near.rows(np.array([anchors[0] + 1 if anchors[1] != anchors[0] + 1 else anchors[0] - 1]))


def test_circle_pairs_agree_with_view_masks_on_a_real_part():
    sample = poisson_disk_sample(bundled_parts()["ring"].load(), 2e6, seed=1)
    points, normals = sample.points, sample.normals
    anchors = anchor_points(points, 3e-3, seed=0)
    poses = poses_at(points, normals, anchors, CAM, tilts_rad=(math.radians(30),), azimuths=3)
    reach = math.hypot(CAM.fov_radius_m * 1.02, CAM.dof_m / 2)
    sites = np.unique(poses.anchors)
    indptr, near = radius_pairs(points, points[sites], reach)
    pose_ids, point_ids = circle_pairs(
        indptr,
        near,
        np.searchsorted(sites, poses.anchors),
        poses.positions,
        poses.directions,
        points,
        normals,
        standoff_m=CAM.standoff_m,
        half_band_m=CAM.dof_m / 2,
        max_incidence_rad=MAX_INC,
        radius_m=CAM.fov_radius_m,
    )
    found = np.zeros((len(poses), len(points)), bool)
    found[pose_ids, point_ids] = True
    expected = view_masks(
        poses.positions, poses.directions, points, normals, CAM, max_incidence_rad=MAX_INC
    ).imaged
    assert expected.sum() > 10 * len(poses)  # a real test: many pairs
    # float rounding may flip a pair exactly on a limit, nothing more
    assert np.count_nonzero(found != expected) <= 1e-4 * expected.sum()


@pytest.mark.parametrize("footprint", ["circle", "square"])
def test_coverage_matrix_equals_the_independent_check_on_an_occluding_part(footprint):
    # the T-stiffener's web hides part of its flange from tilted views: line of sight counts
    mesh = bundled_parts()["t_stiffener"].load()
    sample = poisson_disk_sample(mesh, 1e6, seed=2)
    points, normals = sample.points, sample.normals
    anchors = anchor_points(points, 4e-3, seed=0)
    poses = poses_at(points, normals, anchors, CAM, tilts_rad=(math.radians(40),), azimuths=3)
    cand = candidate_views(poses, footprint, rolls=2)
    caster = RayCaster.for_mesh(mesh)
    matrix = coverage_matrix(
        cand, points, points, normals, CAM, caster, max_incidence_rad=MAX_INC, footprint=footprint
    ).tocoo()
    found = set(zip(matrix.col.tolist(), matrix.row.tolist(), strict=True))
    views, near = imaged_pairs(
        cand.positions,
        cand.directions,
        points,
        normals,
        CAM,
        caster,
        max_incidence_rad=MAX_INC,
        footprint=footprint,
        ups=cand.ups,
    )
    expected = set(zip(views.tolist(), near.tolist(), strict=True))
    unoccluded = view_masks(
        cand.positions,
        cand.directions,
        points,
        normals,
        CAM,
        max_incidence_rad=MAX_INC,
        footprint=footprint,
        ups=cand.ups,
    ).imaged.sum()
    assert len(expected) > 10 * len(cand) and len(expected) < 0.98 * unoccluded  # occlusion bites
    # float rounding may flip a pair exactly on a limit, nothing more
    assert len(found ^ expected) <= 1e-4 * len(expected)


def test_refocus_centres_the_band_on_a_cylinder_s_depth_range():
    # outside of a cylinder of radius 12 mm: over the FOV circle the wall falls away by the
    # sagitta r - sqrt(r² - x²), so the best focal plane lies about half of it behind the anchor
    radius, height = 12e-3, 30e-3
    theta = np.linspace(-0.8, 0.8, 400)
    z = np.linspace(-height / 2, height / 2, 200)
    tt, zz = np.meshgrid(theta, z)
    points = np.column_stack([radius * np.cos(tt.ravel()), radius * np.sin(tt.ravel()), zz.ravel()])
    normals = np.column_stack([np.cos(tt.ravel()), np.sin(tt.ravel()), np.zeros(tt.size)])
    anchor = np.array([int(np.argmin(np.linalg.norm(points - [radius, 0, 0], axis=1)))])
    poses = poses_at(points, normals, anchor, CAM)
    moved = refocus(
        poses, points, points, normals, CAM, max_incidence_rad=MAX_INC, radius_m=CAM.fov_radius_m
    )
    r = CAM.fov_radius_m
    sagitta = radius - math.sqrt(radius**2 - r**2)
    assert sagitta > 0.5e-3  # the case matters: the wall leaves a 4 mm band's middle
    assert moved.shift_m[0] == pytest.approx(sagitta / 2, abs=0.15e-3)
    # the camera moved toward the part by the shift, along its axis
    np.testing.assert_allclose(
        moved.positions[0] - poses.positions[0], poses.directions[0] * moved.shift_m[0]
    )
