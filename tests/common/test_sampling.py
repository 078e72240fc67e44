"""Tests of common.sampling: uniform and Poisson-disk points on the surface, with face normals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from common.camera import CameraModel
from common.mesh import mesh_from_arrays
from common.sampling import planning_density, poisson_disk_sample, sample_spacing, uniform_sample

CAM = CameraModel.preset("paper")


@pytest.fixture(scope="module")
def plate():
    # a 20 x 20 mm plate at z = 0 split into triangles of 100, 100 and 200 mm²
    v = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [10, 0, 0]], dtype=float)
    f = np.array([[0, 4, 3], [4, 1, 2], [4, 2, 3]])
    return mesh_from_arrays(v, f, units="mm", name="plate")


@pytest.fixture(scope="module")
def cube():
    box = trimesh.creation.box(extents=(0.03, 0.03, 0.03))
    return mesh_from_arrays(box.vertices, box.faces, units="m", name="cube")


def _on_cube_surface(points: np.ndarray, half: float) -> np.ndarray:
    """Distance of each point from the surface of the axis-aligned cube of half-side ``half``."""
    return np.abs(np.max(np.abs(points), axis=1) - half)


def test_planning_density_and_spacing():
    assert planning_density(CAM, 100) * CAM.fov_area_m2 == pytest.approx(100, rel=1e-12)
    assert planning_density(CAM, 40) * 1e-6 == pytest.approx(40 / 104.58, rel=1e-4)
    assert sample_spacing(1e6) == pytest.approx(0.5e-3, rel=1e-15)  # 1 point/mm²
    assert sample_spacing(4e6) == pytest.approx(0.25e-3, rel=1e-15)


def test_uniform_sample_lies_on_the_plate(plate):
    sample = uniform_sample(plate, 10e6, seed=0)
    assert len(sample) == 4000  # ceil(10/mm² x 400 mm²)
    assert np.max(np.abs(sample.points[:, 2])) < 1e-9
    assert sample.points[:, :2].min() >= 0.0
    assert sample.points[:, :2].max() <= 0.02
    np.testing.assert_array_equal(sample.normals, np.tile([0.0, 0.0, 1.0], (4000, 1)))


def test_uniform_sample_points_lie_in_their_faces(plate):
    sample = uniform_sample(plate, 10e6, seed=1)
    tri = plate.vertices[plate.faces[sample.face_ids]][:, :, :2]
    # barycentric coordinates of each point in its own face are all within [0, 1]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    p = sample.points[:, :2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    l1 = (
        (b[:, 1] - c[:, 1]) * (p[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (p[:, 1] - c[:, 1])
    ) / den
    l2 = (
        (c[:, 1] - a[:, 1]) * (p[:, 0] - c[:, 0]) + (a[:, 0] - c[:, 0]) * (p[:, 1] - c[:, 1])
    ) / den
    bary = np.column_stack([l1, l2, 1 - l1 - l2])
    assert bary.min() >= -1e-12
    assert bary.max() <= 1 + 1e-12


def test_uniform_sample_is_uniform_by_area(plate):
    sample = uniform_sample(plate, 50e6, seed=2)  # 20000 points
    share = np.bincount(sample.face_ids, minlength=3) / len(sample)
    np.testing.assert_allclose(share, [0.25, 0.25, 0.5], atol=0.015)
    # and uniform within the plate: each 5 x 5 mm cell holds 1/16 of the points
    cells = np.floor(sample.points[:, :2] / 5e-3).astype(int).clip(0, 3)
    counts = np.bincount(cells[:, 0] * 4 + cells[:, 1], minlength=16) / len(sample)
    np.testing.assert_allclose(counts, 1 / 16, atol=0.01)


def test_uniform_sample_on_a_cube(cube):
    sample = uniform_sample(cube, 10e6, seed=3)
    assert len(sample) == math.ceil(10e6 * 6 * 0.03**2)  # 54000
    assert _on_cube_surface(sample.points, 0.015).max() < 1e-9
    # the normal is the axis along which the point reaches the surface
    axis = np.argmax(np.abs(sample.points), axis=1)
    expected = np.zeros_like(sample.points)
    expected[np.arange(len(sample)), axis] = np.sign(sample.points[np.arange(len(sample)), axis])
    np.testing.assert_allclose(sample.normals, expected, atol=1e-12)


def test_uniform_sample_is_seeded(plate):
    first = uniform_sample(plate, 1e6, seed=5)
    again = uniform_sample(plate, 1e6, seed=5)
    other = uniform_sample(plate, 1e6, seed=6)
    np.testing.assert_array_equal(first.points, again.points)
    np.testing.assert_array_equal(first.face_ids, again.face_ids)
    assert not np.array_equal(first.points, other.points)


def test_uniform_sample_has_at_least_one_point(plate):
    assert len(uniform_sample(plate, 1.0, seed=0)) == 1


def test_poisson_disk_sample_lies_on_the_cube_with_face_normals(cube):
    density = planning_density(CAM, 100)
    sample = poisson_disk_sample(cube, density, seed=0)
    assert len(sample) == round(density * cube.area_m2)  # 5163
    assert _on_cube_surface(sample.points, 0.015).max() < 1e-9
    np.testing.assert_array_equal(sample.normals, cube.face_normals[sample.face_ids])
    # the face found for each point is one the point lies on
    on_face = np.abs(
        np.sum(
            (sample.points - cube.vertices[cube.faces[sample.face_ids, 0]]) * sample.normals, axis=1
        )
    )
    assert on_face.max() < 1e-9


def test_poisson_disk_sample_is_evener_than_a_uniform_one(plate):
    from scipy.spatial import cKDTree

    density = 4e6
    disk = poisson_disk_sample(plate, density, seed=0)
    assert len(disk) == 1600
    assert np.max(np.abs(disk.points[:, 2])) < 1e-9
    uniform = uniform_sample(plate, density, seed=0)
    nearest_disk = cKDTree(disk.points).query(disk.points, k=2)[0][:, 1]
    nearest_uniform = cKDTree(uniform.points).query(uniform.points, k=2)[0][:, 1]
    assert nearest_disk.min() > 4 * nearest_uniform.min()
    assert nearest_disk.std() / nearest_disk.mean() < nearest_uniform.std() / nearest_uniform.mean()


def test_poisson_disk_sample_is_seeded(cube):
    density = planning_density(CAM, 40)
    first = poisson_disk_sample(cube, density, seed=4)
    again = poisson_disk_sample(cube, density, seed=4)
    other = poisson_disk_sample(cube, density, seed=5)
    np.testing.assert_array_equal(first.points, again.points)
    assert not np.array_equal(first.points, other.points)
