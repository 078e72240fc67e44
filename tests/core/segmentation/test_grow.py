"""Tests of core.segmentation.grow: regions grown over normals and curvature, and stage 1
run within them (the paper's future work, section 4.2)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from common.camera import CameraModel
from common.mesh import mesh_from_arrays
from common.models import PlanSettings
from common.sampling import planning_density, poisson_disk_sample, sample_spacing
from core.parts import bundled_parts
from core.pipeline import plan_part
from core.segmentation.grow import grow_regions, surface_variation
from core.segmentation.planar import segment_planar, segment_planar_regions

CAM = CameraModel.preset("paper")
DENSITY = planning_density(CAM, 100)  # the pipeline's default planning density
RADIUS = 4 * sample_spacing(DENSITY)  # as the pipeline grows regions
MAX_ANGLE = math.radians(15.0)


@pytest.fixture(scope="module")
def stiffener():
    """The real T-stiffener, its facets (faces of the part) and a planning sample."""
    mesh = bundled_parts()["t_stiffener"].load()
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    facet_of_face = np.full(len(mesh.faces), -1)
    for i, facet in enumerate(tm.facets):
        facet_of_face[facet] = i
    return mesh, tm, facet_of_face, poisson_disk_sample(mesh, DENSITY, seed=0)


def _assert_one_face_per_region(normals: np.ndarray, labels: np.ndarray) -> None:
    """Every region's normals lie within the angle threshold of its mean normal."""
    for region in range(int(labels.max()) + 1):
        n = normals[labels == region]
        axis = n.sum(axis=0) / np.linalg.norm(n.sum(axis=0))
        assert np.min(n @ axis) >= math.cos(MAX_ANGLE), f"region {region} wraps an edge"


def test_t_stiffener_regions_are_its_faces_thin_edges_included(stiffener):
    _, tm, facet_of_face, sample = stiffener
    grown = grow_regions(sample.points, sample.normals, radius_m=RADIUS)
    _assert_one_face_per_region(sample.normals, grown.labels)
    # regions and the part's 10 flat faces correspond one to one
    facet = facet_of_face[sample.face_ids]
    assert (facet >= 0).all() and len(tm.facets) == 10
    assert grown.k == 10
    pairs = np.unique(np.column_stack([grown.labels, facet]), axis=0)
    assert len(pairs) == 10
    # the thin faces, under 2.5 mm wide (flange edges, web top), are regions of their own
    thin = []
    for i, faces in enumerate(tm.facets):
        corners = tm.vertices[np.unique(tm.faces[faces])]
        extent = np.sort(np.ptp(corners, axis=0))
        if extent[1] < 2.5e-3:
            thin.append(i)
    assert len(thin) == 3
    for i in thin:
        regions = np.unique(grown.labels[facet == i])
        assert len(regions) == 1
        assert set(facet[grown.labels == regions[0]]) == {i}


@pytest.mark.parametrize("extents", [(0.03, 0.03, 0.03), (0.04, 0.02, 0.003)])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_box_grows_exactly_its_six_faces(extents, seed):
    # the second box is a plate whose four edge faces are 3 mm thin
    mesh = mesh_from_arrays(*_box(extents), units="m")
    sample = poisson_disk_sample(mesh, DENSITY, seed=seed)
    grown = grow_regions(sample.points, sample.normals, radius_m=RADIUS)
    assert grown.k == 6
    normals = [np.unique(sample.normals[grown.labels == r].round(9), axis=0) for r in range(6)]
    assert all(len(n) == 1 for n in normals)  # one normal per region: one face
    np.testing.assert_array_equal(np.sort(np.vstack(normals) @ [1, 2, 3]), [-3, -2, -1, 1, 2, 3])
    np.testing.assert_array_equal(grown.sizes, np.bincount(grown.labels))


def _box(extents: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    tm = trimesh.creation.box(extents=extents)
    return tm.vertices, tm.faces


def _fillet(radius_m: float, pitch_m: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """A floor and a wall 6 mm wide joined by a quarter-cylinder fillet, on a regular grid."""
    ys = np.arange(0, 0.01, pitch_m)
    floor_x = np.arange(-0.006, 0, pitch_m)
    arc = np.arange(0, math.pi / 2, pitch_m / radius_m)
    wall_z = np.arange(radius_m, radius_m + 0.006, pitch_m)
    rows = [([x, y, 0.0], [0, 0, 1.0]) for x in floor_x for y in ys]
    rows += [
        ([radius_m * math.sin(t), y, radius_m * (1 - math.cos(t))], [-math.sin(t), 0, math.cos(t)])
        for t in arc
        for y in ys
    ]
    rows += [([radius_m, y, z], [-1.0, 0, 0]) for z in wall_z for y in ys]
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


def test_curvature_stops_growth_through_a_fillet_the_angle_test_lets_through():
    points, normals = _fillet(1e-3)
    kw = {"radius_m": 6e-4, "max_angle_rad": MAX_ANGLE}
    # neighbouring normals differ by under 15° all round the fillet: one region on angle alone
    assert grow_regions(points, normals, max_curvature=np.inf, **kw).k == 1
    grown = grow_regions(points, normals, max_curvature=0.004, **kw)
    floor, wall = grown.labels[normals[:, 2] == 1], grown.labels[normals[:, 0] == -1]
    assert len(set(floor)) == 1 and len(set(wall)) == 1
    assert floor[0] != wall[0]
    assert grown.curvature[normals[:, 2] == 1].min() == pytest.approx(0.0, abs=1e-12)


def test_surface_variation_is_zero_on_a_plane_and_grows_with_curvature():
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.random((200, 2)), np.zeros(200)])
    up = np.tile([0, 0, 1.0], (200, 1))
    _, idx = cKDTree(flat).query(flat, k=13)
    valid = np.ones((200, 12), dtype=bool)
    np.testing.assert_allclose(surface_variation(flat, up, idx[:, 1:], valid), 0.0, atol=1e-12)
    sigma = []
    for radius in (1.0, 0.5):  # the same neighbourhoods on tighter spheres
        direction = np.column_stack([flat[:, :2] - 0.5, np.full(200, radius)])
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        sphere = direction * radius
        sigma.append(np.median(surface_variation(sphere, direction, idx[:, 1:], valid)))
    assert 0 < sigma[0] < sigma[1] <= 1 / 3


def test_tiny_regions_join_a_neighbour():
    mesh = mesh_from_arrays(*_box((0.03, 0.03, 0.03)), units="m")
    sample = poisson_disk_sample(mesh, DENSITY, seed=0)
    keep = grow_regions(sample.points, sample.normals, radius_m=RADIUS, min_points=1)
    merged = grow_regions(sample.points, sample.normals, radius_m=RADIUS, min_points=10_000)
    assert keep.k == 6
    assert merged.k == 1  # every region is tiny: they join until one is left


def test_bad_input_names_the_fix():
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        grow_regions(np.zeros((5, 2)), np.zeros((5, 2)))
    assert grow_regions(np.zeros((0, 3)), np.zeros((0, 3))).k == 0


def test_stage_one_within_regions_never_straddles_them(stiffener):
    _, _, _, sample = stiffener
    grown = grow_regions(sample.points, sample.normals, radius_m=RADIUS)
    kw = {"max_incidence_rad": math.radians(60), "neighbour_m": RADIUS, "seed": 3}
    planar = segment_planar_regions(sample.points, sample.normals, grown.labels, CAM, **kw)
    pairs = np.unique(np.column_stack([planar.labels, grown.labels]), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs) == planar.k  # one region per patch
    np.testing.assert_array_equal(np.unique(planar.labels), np.arange(planar.k))
    assert planar.iterations == len(planar.tried) >= grown.k
    # one restart is the paper's one initialisation per K: the same patches as before
    plain = segment_planar(sample.points, sample.normals, CAM, **kw)
    again = segment_planar(sample.points, sample.normals, CAM, restarts=1, **kw)
    np.testing.assert_array_equal(plain.labels, again.labels)
    assert plain.tried == again.tried


def test_plan_with_presegmentation_on_the_t_stiffener():
    mesh = bundled_parts()["t_stiffener"].load()
    settings = PlanSettings(presegment="region_growing")
    run = plan_part(mesh, CAM, settings)
    metrics = run.plan.metrics
    assert metrics.constraint_violation == 0.0
    assert metrics.coverage >= 0.997  # verified, 10 points per mm²
    assert metrics.planar_patches == 10
    assert json.loads(run.plan.to_json())["settings"]["presegment"] == "region_growing"
    # deterministic for a seed: the same bytes again
    assert plan_part(mesh, CAM, settings).plan.to_json() == run.plan.to_json()


def test_default_settings_leave_the_new_fields_out_of_plan_files():
    assert "presegment" not in PlanSettings().model_dump()
    assert "planar_restarts" not in PlanSettings().model_dump_json()
    custom = PlanSettings(presegment="region_growing", planar_restarts=3)
    assert PlanSettings.model_validate_json(custom.model_dump_json()) == custom
    assert PlanSettings.model_validate(PlanSettings().model_dump()) == PlanSettings()
