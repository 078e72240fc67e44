"""Tests of core.segmentation.fov (stage 2): every segment fits its nominal view, CV exactly 0."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import trimesh

from common.camera import CameraModel
from common.mesh import mesh_from_arrays
from common.placement import segment_fit, view_positions
from common.sampling import planning_density, poisson_disk_sample, sample_spacing
from common.segments import segment_frames
from core.segmentation.fov import FovSettings, k_bounds, score, segment_patch
from core.segmentation.planar import segment_planar

CAM = CameraModel.preset("paper")
MAX_INC = math.radians(60.0)
DENSITY = planning_density(CAM, 40)  # 40 points per FOV circle
MARGIN = 0.25 * sample_spacing(DENSITY)
SEARCHES = ["exp", "bo", "auto"]
SEEDS = [0, 1, 2]


def _settings(search: str = "auto", **changes) -> FovSettings:
    return FovSettings(
        density_per_m2=changes.pop("density_per_m2", DENSITY),
        max_incidence_rad=MAX_INC,
        fov_margin_m=changes.pop("fov_margin_m", MARGIN),
        search=search,
        **changes,
    )


def _plate(width: float, height: float | None = None):
    height = width if height is None else height
    v = np.array([[0, 0, 0], [width, 0, 0], [width, height, 0], [0, height, 0]], float)
    return mesh_from_arrays(v, [[0, 1, 2], [0, 2, 3]], units="m")


@pytest.fixture(scope="module")
def plates():
    """Planning samples of 30 mm (K_min 9, below the BO threshold) and 40 mm (K_min 16) plates."""
    return {
        size: [poisson_disk_sample(_plate(size), DENSITY, seed=s) for s in SEEDS]
        for size in (0.03, 0.04)
    }


@pytest.fixture(scope="module")
def sphere_patches():
    """Stage-1 patches of a 12 mm sphere, as (points, normals) pairs."""
    tm = trimesh.creation.icosphere(subdivisions=4, radius=0.012)
    mesh = mesh_from_arrays(tm.vertices, tm.faces, units="m")
    sample = poisson_disk_sample(mesh, DENSITY, seed=0)
    planar = segment_planar(
        sample.points,
        sample.normals,
        CAM,
        max_incidence_rad=MAX_INC,
        neighbour_m=4 * sample_spacing(DENSITY),
        seed=0,
    )
    masks = [planar.labels == i for i in range(planar.k)]
    return [(sample.points[m], sample.normals[m]) for m in masks]


def _independent_cv(points, normals, labels, k, fov_margin_m=MARGIN) -> float:
    """Eq. 4 recomputed here from the segment frames, without common.imaging."""
    frames = segment_frames(points, normals, labels, k)
    positions = view_positions(frames, CAM)[labels]
    axis = -frames.axes[labels]
    rel = points - positions
    depth = np.sum(rel * axis, axis=1)
    radial = np.sqrt(np.maximum(np.sum(rel * rel, axis=1) - depth**2, 0.0))
    in_fov = (depth > 0) & (radial <= (CAM.fov_radius_m - fov_margin_m) * depth / CAM.standoff_m)
    in_dof = np.abs(depth - CAM.standoff_m) <= CAM.dof_m / 2
    cos_inc = -np.sum(rel * normals, axis=1) / np.linalg.norm(rel, axis=1)
    ok = in_fov & in_dof & (cos_inc >= math.cos(MAX_INC))
    per_segment = [1 - ok[labels == i].mean() for i in range(k)]
    return float(np.mean(per_segment))


def _check(points, normals, result, settings: FovSettings) -> None:
    """The invariants of a stage-2 result, recomputed independently."""
    k = result.k
    np.testing.assert_array_equal(np.unique(result.labels), np.arange(k))
    assert result.labels.shape == (len(points),)
    imaged, _ = segment_fit(
        points,
        normals,
        result.labels,
        k,
        CAM,
        max_incidence_rad=MAX_INC,
        fov_margin_m=settings.fov_margin_m,
    )
    assert imaged.all(), f"{(~imaged).sum()} points outside their segment's view"
    assert _independent_cv(points, normals, result.labels, k, settings.fov_margin_m) == 0.0
    assert score(points, normals, result.labels, CAM, settings).cv == 0.0
    k_min, k_max = k_bounds(points, CAM, settings.density_per_m2)
    assert k_min <= k
    assert k_max == 3 * k_min
    # the search's choice plus the repairs make the final segmentation
    assert result.iterations == len(result.tried)
    assert result.splits >= 0
    assert (result.splits == 0) == (result.search_cv == 0.0)
    assert k - result.splits in result.tried  # the K the search chose
    assert 0.0 < result.pe <= 1.5  # a segment may hold a few more than the mean count


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", [0.03, 0.04])
def test_plate_segments_all_fit(plates, size, search, seed):
    sample = plates[size][seed]
    settings = _settings(search)
    result = segment_patch(sample.points, sample.normals, CAM, settings, seed=seed)
    _check(sample.points, sample.normals, result, settings)
    # auto picks BO from K_min = 16 on: the 40 mm plate (K_min 16), not the 30 mm one (9)
    expected = search if search != "auto" else ("exp" if size == 0.03 else "bo")
    assert result.method == expected
    if result.method == "exp":
        assert result.tried[0] == k_bounds(sample.points, CAM, DENSITY)[0]


@pytest.mark.parametrize("seed", SEEDS)
def test_plate_segments_fit_their_enclosing_circle(plates, seed):
    # on a flat plate each view looks straight down on its segment's enclosing-circle centre:
    # every point within R - margin of it, in the plane
    sample = plates[0.03][seed]
    result = segment_patch(sample.points, sample.normals, CAM, _settings("exp"), seed=seed)
    frames = segment_frames(sample.points, sample.normals, result.labels, result.k)
    np.testing.assert_allclose(frames.axes, np.tile([0.0, 0.0, 1.0], (result.k, 1)), atol=1e-12)
    positions = view_positions(frames, CAM)
    np.testing.assert_allclose(positions[:, 2], CAM.standoff_m, atol=1e-12)
    offset = sample.points[:, :2] - positions[result.labels, :2]
    assert np.linalg.norm(offset, axis=1).max() <= CAM.fov_radius_m - MARGIN


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("seed", SEEDS)
def test_sphere_patches_segments_all_fit(sphere_patches, search, seed):
    assert len(sphere_patches) >= 6
    settings = _settings(search)
    for points, normals in sphere_patches:
        result = segment_patch(points, normals, CAM, settings, seed=seed)
        _check(points, normals, result, settings)


@pytest.mark.parametrize("search", SEARCHES)
@pytest.mark.parametrize("seed", SEEDS)
def test_plate_smaller_than_the_fov_is_one_segment(search, seed):
    # 7 x 7 mm: half-diagonal 4.95 mm < R - margin = 5.57 mm
    sample = poisson_disk_sample(_plate(0.007), DENSITY, seed=seed)
    result = segment_patch(sample.points, sample.normals, CAM, _settings(search), seed=seed)
    assert result.k == 1
    assert not result.labels.any()
    assert result.splits == 0
    assert result.search_cv == 0.0
    _check(sample.points, sample.normals, result, _settings(search))


def test_k_bounds_by_area():
    # the planning density puts exactly 40 points in a FOV circle: K_min = ceil(n / 40)
    for seed in SEEDS:
        sample = poisson_disk_sample(_plate(0.03), DENSITY, seed=seed)
        n = len(sample)
        assert n == round(DENSITY * 0.03**2) == 344
        assert k_bounds(sample.points, CAM, DENSITY) == (9, 27)  # ceil(344 / 40)


def test_k_bounds_by_length():
    # a 100 x 2 mm strip: 8.7 FOV diameters long but only 1.9 FOV areas
    sample = poisson_disk_sample(_plate(0.1, 0.002), DENSITY, seed=0)
    assert math.ceil(len(sample) / 40) == 2
    assert k_bounds(sample.points, CAM, DENSITY) == (9, 27)


def test_k_bounds_of_a_single_point():
    assert k_bounds(np.zeros((1, 3)), CAM, DENSITY) == (1, 3)


def test_search_that_fails_is_repaired_by_splitting(plates):
    # a density 10x the real one makes K_min (and 3·K_min) far too small for the BO to reach
    # a valid K: the result must still have CV = 0, the splits making up the difference
    sample = plates[0.04][0]
    settings = _settings("bo", density_per_m2=10 * DENSITY)
    result = segment_patch(sample.points, sample.normals, CAM, settings, seed=0)
    k_min, k_max = k_bounds(sample.points, CAM, settings.density_per_m2)
    assert result.tried[0] >= k_min
    assert max(result.tried) <= k_max < 25  # the plate needs about 25 segments
    assert result.search_cv > 0.0
    assert result.splits > 0
    chosen = result.k - result.splits
    assert chosen in result.tried
    _check(sample.points, sample.normals, result, settings)


def test_score_counts_points_outside_their_view():
    # two segments on a plate: one of 3 points that fits, one spanning 20 mm that cannot
    points = np.array(
        [[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [0.1, 0, 0], [0.12, 0, 0], [0.11, 0, 0]], float
    )
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    labels = np.array([0, 0, 0, 1, 1, 1])
    result = score(points, normals, labels, CAM, _settings(fov_margin_m=0.0))
    # segment 1's view is over x = 0.11: the points at 0.10 and 0.12 are 10 mm off axis
    assert result.cv == pytest.approx((0 + 2 / 3) / 2, rel=1e-12)
    assert not result.valid
    max_in = DENSITY * CAM.fov_area_m2  # 40
    assert result.pe == pytest.approx((3 / max_in + 1 / max_in) / 2, rel=1e-12)
    assert result.cost == pytest.approx(100 * result.cv, rel=1e-12)  # φ = 0 while CV >= 0.001


def test_segment_patch_is_deterministic(plates):
    sample = plates[0.04][1]
    runs = [
        segment_patch(sample.points, sample.normals, CAM, _settings("bo"), seed=3) for _ in "ab"
    ]
    np.testing.assert_array_equal(runs[0].labels, runs[1].labels)
    assert runs[0].tried == runs[1].tried


def test_coincident_points_that_no_one_view_images_are_split_apart():
    # three samples at one spot with normals 0° and ±70°: one view cannot image all three
    # (70° > 60°), but {0°, +70°} and {-70°} each fit, so a CV = 0 segmentation exists
    a = math.radians(70.0)
    points = np.zeros((3, 3))
    normals = np.array([[0.0, 0, 1], [math.sin(a), 0, math.cos(a)], [-math.sin(a), 0, math.cos(a)]])
    settings = _settings("exp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn: fewer distinct points than clusters
        result = segment_patch(points, normals, CAM, settings, seed=0)
    imaged, _ = segment_fit(
        points, normals, result.labels, result.k, CAM, max_incidence_rad=MAX_INC
    )
    assert imaged.all()
