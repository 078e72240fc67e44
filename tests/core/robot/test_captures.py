"""Executed coverage: a hidden wall is never captured, and the captures of the hollow cylinder's
plan record what the plan's own verification promised."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.imaging import view_masks
from common.models import PlanSettings
from common.raycast import RayCaster
from common.sampling import uniform_sample
from core.pipeline import PlanRun, plan_part
from core.robot.captures import captured_points, compare_coverage, executed_coverage
from core.robot.cell import camera_pose
from core.robot.lights import adaptive_pattern, led_ring
from core.robot.render import image_geometry, render, to_camera, viewpoint_pose
from core.shapes import hollow_cylinder

CAMERA = CameraModel.preset("paper")
#: Resolution of the captures checked for coverage: 90 µm pixels keep 405 views fast.
COVERAGE_RESOLUTION_PX = 128


def test_far_wall_behind_the_near_wall_is_not_captured() -> None:
    """Focused through the near wall onto the far wall's inner face: the planner's predicate
    images it (occlusion aside), the capture does not."""
    mesh = hollow_cylinder()
    position = np.array([-0.0345 + CAMERA.standoff_m, 0.0, 0.025])
    direction = np.array([-1.0, 0.0, 0.0])
    frame = image_geometry(mesh, CAMERA, camera_pose(position, direction, [0.0, 0.0, 1.0]))
    sample = uniform_sample(mesh, 10e6, seed=1)
    far = sample.points[:, 0] < -0.03
    masks = view_masks(
        position[None],
        direction[None],
        sample.points,
        sample.normals,
        CAMERA,
        max_incidence_rad=math.radians(60),
    )
    behind = masks.imaged[0] & far
    assert behind.sum() > 500  # the test has teeth
    assert not captured_points([frame], sample.points[behind]).any()
    assert not frame.in_focus.any()  # the near wall is 74 mm before the focal plane


@pytest.fixture(scope="module")
def planned() -> PlanRun:
    # a lighter sample and check than the defaults: the comparison, not the density, is tested
    return plan_part(
        hollow_cylinder(), CAMERA, PlanSettings(points_per_fov=40, verify_points_per_mm2=4)
    )


@pytest.mark.slow
def test_captures_cover_what_the_plan_verified(planned: PlanRun) -> None:
    mesh = hollow_cylinder()
    caster = RayCaster.for_mesh(mesh)
    views = planned.plan.viewpoints
    frames = [
        image_geometry(
            mesh,
            CAMERA,
            viewpoint_pose(v),
            caster=caster,
            resolution_px=COVERAGE_RESOLUTION_PX,
            focus_distance_m=v.focus_distance,
        )
        for v in views
    ]
    points = planned.coverage.points  # the plan's own verification sample
    circle = compare_coverage(
        executed_coverage(mesh, frames, points=points, field="circle"), planned.coverage
    )
    image = compare_coverage(executed_coverage(mesh, frames, points=points), planned.coverage)
    print(
        f"\n{len(views)} views; planned {circle.planned:.5f}; executed (FOV circle) "
        f"{circle.executed:.5f}, ratio {circle.ratio:.5f}, recall {circle.recall:.5f}; "
        f"executed (whole image) {image.executed:.5f}, ratio {image.ratio:.5f}"
    )
    assert circle.ratio >= 0.99 and circle.recall >= 0.99
    assert image.ratio >= circle.ratio and image.recall >= circle.recall


@pytest.mark.slow
def test_full_renders_of_plan_views_show_their_segment_lit(planned: PlanRun) -> None:
    """Full renders (adaptive LEDs, shading, defocus) of a few of the plan's views at 256 px."""
    mesh = hollow_cylinder()
    caster = RayCaster.for_mesh(mesh)
    ring = led_ring()
    views = planned.plan.viewpoints[:: max(1, len(planned.plan.viewpoints) // 5)]
    for v in views:
        pose = viewpoint_pose(v)
        members = planned.view_of_point == v.id
        points, normals = to_camera(
            pose, planned.sample.points[members], planned.sample.normals[members]
        )
        assert normals is not None
        pattern = adaptive_pattern(ring, points, normals)
        shot = render(mesh, CAMERA, pose, ring, pattern, caster=caster)
        assert shot.frame.in_focus.any()
        assert shot.image[shot.frame.in_focus].min() > 0
