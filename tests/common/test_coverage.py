"""Tests of common.coverage: verified coverage of a flat plate, with and without an occluder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.coverage import imaged_pairs, verify_coverage
from common.imaging import view_masks
from common.mesh import mesh_from_arrays
from common.raycast import RayCaster

CAM = CameraModel.preset("paper")
R = CAM.fov_radius_m
D = CAM.standoff_m
MAX_INC = math.radians(60.0)
PLATE_MM = 20.0  # side of the square plate
PLATE_AREA_M2 = (PLATE_MM * 1e-3) ** 2


def _plate_arrays(half_mm: float, z_mm: float = 0.0, first: int = 0):
    v = np.array(
        [
            [-half_mm, -half_mm, z_mm],
            [half_mm, -half_mm, z_mm],
            [half_mm, half_mm, z_mm],
            [-half_mm, half_mm, z_mm],
        ]
    )
    f = np.array([[0, 1, 2], [0, 2, 3]]) + first
    return v, f


@pytest.fixture(scope="module")
def plate():
    v, f = _plate_arrays(PLATE_MM / 2)
    return mesh_from_arrays(v, f, units="mm", name="plate")


@pytest.fixture(scope="module")
def plate_caster(plate):
    return RayCaster.for_mesh(plate)


def _looking_down(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    positions = np.column_stack([xy, np.full(len(xy), D)])
    return positions, np.tile([0.0, 0.0, -1.0], (len(xy), 1))


def _hex_grid(spacing: float, half_width: float) -> np.ndarray:
    """Centres of a hexagonal lattice with nearest-neighbour ``spacing`` over a square."""
    rows = np.arange(-half_width, half_width + spacing, spacing * math.sqrt(3) / 2)
    centres = []
    for i, y in enumerate(rows):
        xs = np.arange(-half_width, half_width + spacing, spacing) + (spacing / 2) * (i % 2)
        centres += [(x, y) for x in xs]
    return np.array(centres)


def test_plate_is_what_the_toys_assume(plate):
    assert plate.area_m2 == pytest.approx(PLATE_AREA_M2, rel=1e-12)
    np.testing.assert_allclose(plate.face_normals, [[0, 0, 1], [0, 0, 1]], atol=1e-15)


def test_dense_hexagonal_grid_covers_the_whole_plate(plate, plate_caster):
    # circles of radius R on a hexagonal lattice cover the plane when spacing <= sqrt(3) R
    centres = _hex_grid(0.95 * math.sqrt(3) * R, PLATE_MM / 2 * 1e-3 + R)
    positions, directions = _looking_down(centres)
    report = verify_coverage(
        plate, positions, directions, CAM, plate_caster, max_incidence_rad=MAX_INC, seed=1
    )
    assert report.samples == math.ceil(10e6 * PLATE_AREA_M2)  # 10 points/mm², 4000
    assert report.coverage == 1.0
    assert report.covered.all()
    assert report.uncovered_m2 == 0.0
    assert report.area_m2 == pytest.approx(PLATE_AREA_M2, rel=1e-12)


def test_sparse_grid_leaves_gaps(plate, plate_caster):
    # spacing 2R on a square lattice: each cell of (2R)² has πR² covered, 78.5 %
    step = 2 * R
    ticks = np.arange(-3, 4) * step
    centres = np.array([(x, y) for x in ticks for y in ticks])
    positions, directions = _looking_down(centres)
    report = verify_coverage(
        plate,
        positions,
        directions,
        CAM,
        plate_caster,
        max_incidence_rad=MAX_INC,
        density_per_m2=40e6,
        seed=2,
    )
    assert 0.70 < report.coverage < 0.95


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_view_covers_a_fov_circle_of_the_plate(plate, plate_caster, seed):
    positions, directions = _looking_down(np.zeros((1, 2)))
    report = verify_coverage(
        plate,
        positions,
        directions,
        CAM,
        plate_caster,
        max_incidence_rad=MAX_INC,
        density_per_m2=40e6,
        seed=seed,
    )
    expected = CAM.fov_area_m2 / PLATE_AREA_M2  # 104.58 / 400 = 0.2615
    assert expected == pytest.approx(0.2615, abs=1e-4)
    assert report.samples == 16000
    assert report.coverage == pytest.approx(expected, rel=0.04)
    # every covered point lies inside the FOV circle, every uncovered one outside
    radial = np.linalg.norm(report.points[:, :2], axis=1)
    np.testing.assert_array_equal(report.covered, radial <= R)
    assert report.uncovered_m2 == pytest.approx((1 - report.coverage) * PLATE_AREA_M2)


def test_view_out_of_focus_covers_nothing(plate, plate_caster):
    positions = np.array([[0.0, 0.0, D + 3e-3]])  # plate 1 mm beyond the DOF band
    report = verify_coverage(
        plate,
        positions,
        np.array([[0.0, 0.0, -1.0]]),
        CAM,
        plate_caster,
        max_incidence_rad=MAX_INC,
    )
    assert report.coverage == 0.0


def test_view_from_below_covers_nothing(plate, plate_caster):
    # the plate faces +z: from below every point is a back face
    report = verify_coverage(
        plate,
        np.array([[0.0, 0.0, -D]]),
        np.array([[0.0, 0.0, 1.0]]),
        CAM,
        plate_caster,
        max_incidence_rad=MAX_INC,
    )
    assert report.coverage == 0.0


def test_an_occluder_casts_its_shadow_out_of_the_coverage():
    # a 4 x 4 mm sheet halfway up (z = 140 mm) shadows an 8 x 8 mm square of the plate, all
    # inside the FOV circle (corner at 5.66 mm < 5.77 mm); the sheet itself is out of focus
    pv, pf = _plate_arrays(PLATE_MM / 2)
    bv, bf = _plate_arrays(2.0, z_mm=140.0, first=4)
    mesh = mesh_from_arrays(np.vstack([pv, bv]), np.vstack([pf, bf]), units="mm")
    caster = RayCaster.for_mesh(mesh)
    assert mesh.area_m2 == pytest.approx(416e-6, rel=1e-12)
    positions, directions = _looking_down(np.zeros((1, 2)))
    report = verify_coverage(
        mesh,
        positions,
        directions,
        CAM,
        caster,
        max_incidence_rad=MAX_INC,
        density_per_m2=40e6,
        seed=3,
    )
    expected = (CAM.fov_area_m2 - 64e-6) / 416e-6  # 0.0976
    assert report.coverage == pytest.approx(expected, rel=0.06)
    on_plate = report.points[:, 2] < 1e-9
    in_shadow = on_plate & np.all(np.abs(report.points[:, :2]) < 4e-3 - 1e-5, axis=1)
    assert in_shadow.sum() > 0.9 * 64 * 40
    assert not report.covered[in_shadow].any()
    assert not report.covered[~on_plate].any()
    lit = on_plate & ~np.all(np.abs(report.points[:, :2]) < 4e-3 + 1e-5, axis=1)
    np.testing.assert_array_equal(
        report.covered[lit], np.linalg.norm(report.points[lit, :2], axis=1) <= R
    )


def test_imaged_pairs_equal_brute_force_over_all_pairs(plate, plate_caster):
    rng = np.random.default_rng(11)
    n = 3000
    points = np.column_stack(
        [rng.uniform(-0.013, 0.013, (n, 2)), rng.uniform(-3e-3, 3e-3, n)]
    )  # around the focal region, some below the plate
    normals = rng.normal(size=(n, 3)) + np.array([0.0, 0.0, 1.5])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    aims = np.column_stack([rng.uniform(-0.006, 0.006, (6, 2)), np.zeros(6)])
    tilt = np.radians(rng.uniform(0, 30, 6))
    azimuth = rng.uniform(0, 2 * math.pi, 6)
    outward = np.column_stack(
        [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)]
    )
    positions = aims + outward * D
    directions = -outward
    view_ids, point_ids = imaged_pairs(
        positions, directions, points, normals, CAM, plate_caster, max_incidence_rad=MAX_INC
    )
    full = view_masks(positions, directions, points, normals, CAM, max_incidence_rad=MAX_INC)
    v, p = np.nonzero(full.imaged)
    seen = plate_caster.line_of_sight(positions[v], points[p])
    expected = set(zip(v[seen].tolist(), p[seen].tolist(), strict=True))
    got = set(zip(view_ids.tolist(), point_ids.tolist(), strict=True))
    assert len(got) == len(view_ids)  # no pair twice
    assert got == expected
    assert len(expected) > 100
    assert (~seen).sum() > 10  # some imaged-but-occluded pairs exercised the ray cast


def test_imaged_pairs_reach_the_corners_of_the_imaged_volume():
    # points just inside the far and near rims of the DOF band, at the rim of the FOV cone
    half = CAM.dof_m / 2
    angles = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    rows = []
    for z in (-0.9999 * half, 0.9999 * half):  # relative to the focal plane z = 0
        radius = 0.9999 * R * (D - z) / D
        rows += [[radius * math.cos(t), radius * math.sin(t), z] for t in angles]
    points = np.array(rows)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    positions, directions = _looking_down(np.zeros((1, 2)))
    # a scene with nothing in the way: a plate a metre to the side
    v, f = _plate_arrays(PLATE_MM / 2)
    aside = RayCaster.for_mesh(mesh_from_arrays(v + np.array([1000.0, 0, 0]), f, units="mm"))
    view_ids, point_ids = imaged_pairs(
        positions, directions, points, normals, CAM, aside, max_incidence_rad=MAX_INC
    )
    np.testing.assert_array_equal(np.sort(point_ids), np.arange(24))
    assert not view_ids.any()
    # and a hair beyond the rims, none
    view_ids, point_ids = imaged_pairs(
        positions,
        directions,
        points * [1.0002, 1.0002, 1.0],
        normals,
        CAM,
        aside,
        max_incidence_rad=MAX_INC,
    )
    assert len(point_ids) == 0


def test_imaged_pairs_of_nothing(plate_caster):
    empty = np.empty((0, 3))
    view_ids, point_ids = imaged_pairs(
        empty,
        empty,
        np.zeros((1, 3)),
        np.array([[0.0, 0.0, 1.0]]),
        CAM,
        plate_caster,
        max_incidence_rad=MAX_INC,
    )
    assert view_ids.shape == point_ids.shape == (0,)
