"""Tests of core.segmentation.planar (stage 1): patches that fit the DOF and incidence limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from common.camera import CameraModel
from common.clustering import kmeans_labels, scaled_features
from common.mesh import mesh_from_arrays
from common.sampling import planning_density, poisson_disk_sample, sample_spacing
from common.segments import segment_frames
from core.segmentation.planar import merge_patches, patches_fit, segment_planar

CAM = CameraModel.preset("paper")
MAX_INC = math.radians(60.0)
DENSITY = planning_density(CAM, 40)
NEIGHBOUR = 4 * sample_spacing(DENSITY)
SEEDS = range(10)


def _mesh(tm: trimesh.Trimesh):
    return mesh_from_arrays(tm.vertices, tm.faces, units="m")


def _sheet(x0: float, y0: float, size: float) -> tuple[np.ndarray, np.ndarray]:
    """A size x size square at z = 0 with its corner at (x0, y0), normals +z (metres)."""
    v = np.array(
        [[x0, y0, 0], [x0 + size, y0, 0], [x0 + size, y0 + size, 0], [x0, y0 + size, 0]], float
    )
    return v, np.array([[0, 1, 2], [0, 2, 3]])


SHAPES = {
    "cube": lambda: _mesh(trimesh.creation.box(extents=(0.03, 0.03, 0.03))),
    "plate": lambda: mesh_from_arrays(*_sheet(0.0, 0.0, 0.04), units="m"),
    "cylinder": lambda: _mesh(trimesh.creation.cylinder(radius=0.01, height=0.02, sections=64)),
    "sphere": lambda: _mesh(trimesh.creation.icosphere(subdivisions=4, radius=0.012)),
}


@pytest.fixture(scope="module")
def samples():
    """Planning samples of every shape, one per seed, built once."""
    out = {}
    for name, build in SHAPES.items():
        mesh = build()
        out[name] = [poisson_disk_sample(mesh, DENSITY, seed=seed) for seed in SEEDS]
    return out


def _planar(sample, seed: int):
    return segment_planar(
        sample.points,
        sample.normals,
        CAM,
        max_incidence_rad=MAX_INC,
        neighbour_m=NEIGHBOUR,
        seed=seed,
    )


def _assert_patches_fit(points: np.ndarray, normals: np.ndarray, labels: np.ndarray) -> None:
    """Every patch fits, recomputed here: depth extent along the mean normal <= DOF, every
    normal within the incidence limit of the mean normal."""
    k = int(labels.max()) + 1
    np.testing.assert_array_equal(np.unique(labels), np.arange(k))  # dense labels
    for label in range(k):
        p, n = points[labels == label], normals[labels == label]
        axis = n.sum(axis=0)
        axis /= np.linalg.norm(axis)
        depth = (p - p.mean(axis=0)) @ axis
        assert np.ptp(depth) <= CAM.dof_m, f"patch {label}: depth {np.ptp(depth) * 1e3:.3f} mm"
        assert np.min(n @ axis) >= math.cos(MAX_INC) - 1e-12, f"patch {label} wraps an edge"


@pytest.mark.parametrize("seed", SEEDS)
def test_cube_gives_exactly_its_six_faces(samples, seed):
    sample = samples["cube"][seed]
    result = _planar(sample, seed)
    assert result.k == 6
    assert int(result.labels.max()) + 1 == 6
    normals_of = [np.unique(sample.normals[result.labels == i], axis=0) for i in range(6)]
    assert all(len(n) == 1 for n in normals_of)  # each patch has one normal: one face
    # and the six patches are the six different faces
    np.testing.assert_array_equal(np.sort(np.vstack(normals_of) @ [1, 2, 3]), [-3, -2, -1, 1, 2, 3])


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_flat_plate_is_one_patch(samples, seed):
    result = _planar(samples["plate"][seed], seed)
    assert result.k == 1
    assert result.searched_k == 1
    assert result.tried == (1,)
    assert result.iterations == 1
    assert not result.labels.any()


@pytest.mark.parametrize("shape", ["cylinder", "sphere", "cube"])
@pytest.mark.parametrize("seed", SEEDS)
def test_every_patch_fits_strictly(samples, shape, seed):
    sample = samples[shape][seed]
    result = _planar(sample, seed)
    assert result.labels.shape == (len(sample),)
    assert result.k == int(result.labels.max()) + 1
    _assert_patches_fit(sample.points, sample.normals, result.labels)
    frames = segment_frames(sample.points, sample.normals, result.labels, result.k)
    assert patches_fit(frames, sample.normals, result.labels, CAM, MAX_INC)
    # merging only joins patches: never more than the search found
    assert 1 <= result.k <= result.searched_k
    assert result.searched_k in result.tried
    assert result.iterations == len(result.tried)


@pytest.mark.parametrize("shape", ["cylinder", "sphere"])
@pytest.mark.parametrize("seed", SEEDS[:4])
def test_the_search_k_is_the_least_valid_of_its_bracket(samples, shape, seed):
    sample = samples[shape][seed]
    result = _planar(sample, seed)
    k = result.searched_k
    assert k > 1  # a curved part needs several patches
    # the binary search ends next to a K it found invalid: recompute that K's clustering
    assert k - 1 in result.tried
    features = scaled_features(sample.points, sample.normals)
    labels = kmeans_labels(features, k - 1, seed=seed)
    frames = segment_frames(sample.points, sample.normals, labels, int(labels.max()) + 1)
    assert not patches_fit(frames, sample.normals, labels, CAM, MAX_INC)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_sphere_needs_at_least_its_diameter_over_the_dof_patches(samples, seed):
    # Archimedes: a slab of thickness h cuts 2πrh of a sphere's area wherever it lies, so
    # patches of depth extent <= DOF cover at most 2πr·DOF each: K >= 4πr² / (2πr·DOF) = 6
    result = _planar(samples["sphere"][seed], seed)
    assert result.k >= math.ceil(2 * 0.012 / CAM.dof_m) == 6


@pytest.mark.parametrize("shape", ["cube", "sphere", "cylinder"])
def test_same_seed_same_patches(samples, shape):
    sample = samples[shape][0]
    first, again = _planar(sample, 7), _planar(sample, 7)
    np.testing.assert_array_equal(first.labels, again.labels)
    assert first.tried == again.tried
    assert first.k == again.k


# --- merging -------------------------------------------------------------------------------


def _cube_face(normals: np.ndarray) -> np.ndarray:
    """Face index 0-5 of each point of an axis-aligned cube, from its normal."""
    axis = np.argmax(np.abs(normals), axis=1)
    return axis * 2 + (normals[np.arange(len(normals)), axis] > 0)


def test_merge_joins_an_oversplit_cube_back_into_its_faces(samples):
    sample = samples["cube"][0]
    p, n = sample.points, sample.normals
    face = _cube_face(n)
    rows, axis = np.arange(len(p)), face // 2
    quadrant = (p[rows, (axis + 1) % 3] > 0) * 2 + (p[rows, (axis + 2) % 3] > 0)
    labels = (face * 4 + quadrant).astype(np.int64)
    assert len(np.unique(labels)) == 24
    merged = merge_patches(p, n, labels, 24, CAM, MAX_INC, NEIGHBOUR)
    assert int(merged.max()) + 1 == 6
    # each merged patch is exactly one whole face
    for label in range(6):
        assert len(np.unique(face[merged == label])) == 1
    assert len({int(face[merged == label][0]) for label in range(6)}) == 6


def test_merge_never_joins_patches_whose_union_does_not_fit(samples):
    sample = samples["cube"][1]
    labels = _cube_face(sample.normals).astype(np.int64)
    assert len(np.unique(labels)) == 6
    merged = merge_patches(sample.points, sample.normals, labels, 6, CAM, MAX_INC, NEIGHBOUR)
    # renumbered by label value, which is already dense
    np.testing.assert_array_equal(merged, labels)


@pytest.mark.parametrize(("gap", "expected"), [(0.2 * NEIGHBOUR, 1), (3 * NEIGHBOUR, 2)])
def test_merge_joins_only_neighbours(gap, expected):
    # two coplanar 10 mm squares: their union always fits, but only neighbours merge
    v1, f1 = _sheet(0.0, 0.0, 0.01)
    v2, f2 = _sheet(0.01 + gap, 0.0, 0.01)
    mesh = mesh_from_arrays(np.vstack([v1, v2]), np.vstack([f1, f2 + 4]), units="m")
    sample = poisson_disk_sample(mesh, DENSITY, seed=0)
    labels = (sample.points[:, 0] > 0.01 + gap / 2).astype(np.int64)
    merged = merge_patches(sample.points, sample.normals, labels, 2, CAM, MAX_INC, NEIGHBOUR)
    assert int(merged.max()) + 1 == expected


def test_patches_fit_is_strict_about_the_dof():
    # two points along the normal, DOF apart: fits; a hair more: does not
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    labels = np.zeros(2, dtype=np.int64)
    for height, fits in [(CAM.dof_m * 0.999, True), (CAM.dof_m * 1.001, False)]:
        points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, height]])
        frames = segment_frames(points, normals, labels, 1)
        assert patches_fit(frames, normals, labels, CAM, MAX_INC) is fits


def test_patches_fit_refuses_a_patch_wrapping_an_edge():
    # normals 130° apart: each is 65° from their mean, beyond the 60° limit
    a = math.radians(65.0)
    normals = np.array([[math.sin(a), 0.0, math.cos(a)], [-math.sin(a), 0.0, math.cos(a)]])
    points = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]])
    labels = np.zeros(2, dtype=np.int64)
    frames = segment_frames(points, normals, labels, 1)
    assert not patches_fit(frames, normals, labels, CAM, MAX_INC)
    assert patches_fit(frames, normals, labels, CAM, math.radians(66.0))
