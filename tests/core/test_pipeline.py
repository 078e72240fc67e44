"""Tests of core.pipeline.plan_part on every paper part: CV = 0, coverage, poses, determinism."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.imaging import paired_view_masks
from common.mesh import load_mesh
from common.models import Plan, PlanSettings
from common.raycast import RayCaster
from core.parts import DATA_DIR
from core.pipeline import COVER_STAGES, STAGES, plan_part
from core.viewpoints.regions import REGION_AXES

PARTS_DIR = DATA_DIR
MANIFEST = json.loads((PARTS_DIR / "parts.json").read_text())
PARTS = {entry["name"]: entry for entry in MANIFEST["parts"]}
CAM = CameraModel.preset("paper")
#: Reduced density for speed: 40 planning points per FOV circle, 4 verification points per mm².
REDUCED = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)


def _mesh(name: str):
    entry = PARTS[name]
    return load_mesh(PARTS_DIR / entry["file"], entry["units"], name=name)


@pytest.fixture(scope="module", params=list(PARTS))
def part(request):
    """(name, mesh, run) of one paper part planned at the reduced density, once per module."""
    mesh = _mesh(request.param)
    return request.param, mesh, plan_part(mesh, CAM, REDUCED)


def test_every_paper_part_is_tested():
    assert len(PARTS) == 7
    assert set(PARTS) == {
        "wing",
        "sphere",
        "ring",
        "bulkhead",
        "cylinder",
        "t_stiffener",
        "decahedron",
    }


def test_part_info_matches_the_manifest(part):
    name, mesh, run = part
    info = run.plan.part
    assert info.name == name
    assert info.units == PARTS[name]["units"]
    assert info.sha256 == mesh.source_sha256
    assert info.faces == len(mesh.faces)
    assert info.area_mm2 == pytest.approx(PARTS[name]["area_mm2"], abs=0.1)
    assert run.plan.camera == CAM
    assert run.plan.settings == REDUCED


def test_constraint_violation_is_zero(part):
    _, _, run = part
    metrics = run.plan.metrics
    assert metrics.constraint_violation == 0.0
    assert metrics.occluded_viewpoints == ()
    assert all(v.hidden_points == 0 for v in run.plan.viewpoints)


def test_every_sample_point_is_imaged_by_its_own_viewpoint(part):
    # recompute eq. 4 from the plan file's poses: FOV, DOF, incidence and line of sight
    _, mesh, run = part
    views = run.plan.viewpoints
    positions = np.array([v.position for v in views])[run.view_of_point]
    directions = np.array([v.direction for v in views])[run.view_of_point]
    imaged = paired_view_masks(
        positions,
        directions,
        run.sample.points,
        run.sample.normals,
        CAM,
        max_incidence_rad=math.radians(REDUCED.max_incidence_deg),
    ).imaged
    seen = RayCaster.for_mesh(mesh).line_of_sight(positions, run.sample.points)
    assert imaged.all()
    assert seen.all()


def test_coverage_at_the_reduced_density(part):
    # at 40 points per FOV circle the strips between the sample points at segment rims and
    # along the parts' edges are wider than at the default 100: about 1 % of the area
    _, mesh, run = part
    metrics = run.plan.metrics
    assert metrics.coverage >= 0.98
    assert metrics.coverage == round(run.coverage.coverage, 6)
    assert run.coverage.samples == math.ceil(4e6 * mesh.area_m2)
    assert metrics.uncovered_mm2 == pytest.approx(
        (1 - run.coverage.coverage) * mesh.area_m2 * 1e6, abs=1e-3
    )


def test_viewpoint_poses_are_well_formed(part):
    _, _, run = part
    views = run.plan.viewpoints
    assert [v.id for v in views] == list(range(len(views)))
    direction = np.array([v.direction for v in views])
    up = np.array([v.up for v in views])
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(direction * up, axis=1), 0.0, atol=1e-9)
    assert all(v.focus_distance == CAM.standoff_m for v in views)
    assert all(0.0 <= v.tilt_deg <= REDUCED.theta_max_deg + 1e-9 for v in views)
    # each focal point lies within the part's bounding box grown by the DOF band
    focal = np.array([v.position for v in views]) + direction * CAM.standoff_m
    low, high = run.sample.points.min(axis=0), run.sample.points.max(axis=0)
    assert np.all(focal >= low - CAM.dof_m) and np.all(focal <= high + CAM.dof_m)


def test_order_is_a_permutation_visiting_regions_in_turn(part):
    _, _, run = part
    views = run.plan.viewpoints
    order = [v.order for v in views]
    assert sorted(order) == list(range(len(views)))
    regions = {v.region for v in views}
    assert {name.split("-")[0] for name in regions} <= set(REGION_AXES)
    assert len(regions) == min(REDUCED.regions, len(views))
    # the visiting sequence takes each region as one contiguous block
    sequence = [v.region for v in sorted(views, key=lambda v: v.order)]
    blocks = [r for i, r in enumerate(sequence) if i == 0 or r != sequence[i - 1]]
    assert len(blocks) == len(regions)


def test_points_are_accounted_for(part):
    _, _, run = part
    plan, metrics = run.plan, run.plan.metrics
    assert sum(v.points for v in plan.viewpoints) == metrics.sample_points == len(run.sample)
    counts = np.bincount(run.view_of_point, minlength=len(plan.viewpoints))
    assert counts.tolist() == [v.points for v in plan.viewpoints]
    assert all(v.points > 0 for v in plan.viewpoints)
    assert metrics.viewpoints == len(plan.viewpoints)
    # stage 2 segments, plus the occlusion splits, are the viewpoints
    assert len(metrics.patches) == metrics.planar_patches
    assert sum(p.points for p in metrics.patches) == metrics.sample_points
    assert sum(p.segments for p in metrics.patches) + metrics.occlusion_splits == len(
        plan.viewpoints
    )
    assert metrics.fov_iterations == sum(p.iterations for p in metrics.patches)
    assert metrics.planar_iterations == len(metrics.planar_tried_k)
    # each viewpoint's points come from its one planar patch
    for i, view in enumerate(plan.viewpoints):
        assert set(run.patch_labels[run.view_of_point == i].tolist()) == {view.planar_patch}


def test_plan_file_round_trips(part):
    _, _, run = part
    text = run.plan.to_json()
    assert json.loads(text)["schema"] == "vantage.plan"
    assert Plan.model_validate_json(text) == run.plan
    assert Plan.model_validate_json(text).to_json() == text
    assert tuple(run.timings) == STAGES


def test_same_settings_give_the_same_bytes_and_another_seed_another_plan(part):
    _, mesh, run = part
    again = plan_part(mesh, CAM, REDUCED)
    assert again.plan.to_json() == run.plan.to_json()
    other = plan_part(mesh, CAM, REDUCED.model_copy(update={"seed": 1}))
    assert other.plan.settings.seed == 1
    assert other.plan.viewpoints != run.plan.viewpoints
    assert other.plan.metrics.constraint_violation == 0.0


@pytest.mark.parametrize("name", list(PARTS))
def test_coverage_at_the_default_planning_density(name):
    run = plan_part(_mesh(name), CAM, PlanSettings(verify_points_per_mm2=4))
    assert run.plan.metrics.constraint_violation == 0.0
    assert run.plan.metrics.coverage >= 0.99


def test_the_cover_method_times_its_own_steps():
    settings = PlanSettings(method="cover", cover_region_mm2=700, verify_points_per_mm2=2)
    run = plan_part(_mesh("cylinder"), CAM, settings)
    assert tuple(run.timings) == COVER_STAGES
    assert run.plan.metrics.candidates and run.plan.metrics.planar_patches == 0
