"""Tests of core.viewpoints.occlusion: clear views into a tube and a pit, by ray casting."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from common.camera import CameraModel
from common.imaging import view_masks
from common.mesh import mesh_from_arrays
from common.placement import view_positions
from common.raycast import RayCaster
from common.sampling import planning_density, poisson_disk_sample
from common.segments import segment_frames
from core.viewpoints.occlusion import OcclusionSettings, choose_view, place_views

CAM = CameraModel.preset("paper")
MAX_INC = math.radians(60.0)
SETTINGS = OcclusionSettings(max_incidence_rad=MAX_INC)
DENSITY = planning_density(CAM, 100)
#: Largest angle between a camera's axis and its ray to a point in the FOV (1.19°).
CONE = math.atan(CAM.fov_radius_m / (CAM.standoff_m - CAM.dof_m / 2))


class Scene:
    """A mesh, its caster and a planning sample."""

    def __init__(self, tm: trimesh.Trimesh, *, repair: bool = False) -> None:
        self.mesh = mesh_from_arrays(tm.vertices, tm.faces, units="m", repair=repair)
        self.caster = RayCaster.for_mesh(self.mesh)
        sample = poisson_disk_sample(self.mesh, DENSITY, seed=0)
        self.points, self.normals = sample.points, sample.normals

    def select(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert mask.sum() >= 8, "the toy segment is too small"
        return self.points[mask], self.normals[mask]


@pytest.fixture(scope="module")
def tube():
    # 10 mm inner radius, 2 mm wall, 20 mm tall (z from -10 to 10 mm), open at both ends
    return Scene(trimesh.creation.annulus(r_min=0.010, r_max=0.012, height=0.020, sections=64))


@pytest.fixture(scope="module")
def pit():
    # an open-topped 20 mm cube, zero wall thickness, normals inward: floor at z = -10 mm
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    keep = box.face_normals[:, 2] < 0.5  # drop the two top triangles
    return Scene(trimesh.Trimesh(box.vertices, box.faces[keep][:, ::-1], process=False))


@pytest.fixture(scope="module")
def plate():
    v = np.array([[0, 0, 0], [0.02, 0, 0], [0.02, 0.02, 0], [0, 0.02, 0]], float)
    return Scene(trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False))


@pytest.fixture(scope="module")
def cavity():
    # a 30 mm block with a closed 20 mm cavity inside: nothing in the cavity can be seen
    outer = trimesh.creation.box(extents=(0.03, 0.03, 0.03))
    inner = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    vertices = np.vstack([outer.vertices, inner.vertices])
    faces = np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)])
    return Scene(trimesh.Trimesh(vertices, faces, process=False))


def _nominal(points, normals):
    frames = segment_frames(points, normals, np.zeros(len(points), np.int64), 1)
    return view_positions(frames, CAM)[0], -frames.axes[0], frames.axes[0]


def _sees_all(caster, position, direction, points, normals) -> bool:
    """Every point imaged (FOV, DOF, incidence) and in line of sight, recomputed here."""
    imaged = view_masks(
        position[None], direction[None], points, normals, CAM, max_incidence_rad=MAX_INC
    ).imaged[0]
    seen = caster.line_of_sight(np.tile(position, (len(points), 1)), points)
    return bool(imaged.all() and seen.all())


def _check_clear_tilted_view(scene, points, normals, min_theta):
    position, direction, _ = _nominal(points, normals)
    nominal_seen = scene.caster.line_of_sight(np.tile(position, (len(points), 1)), points)
    assert not nominal_seen.any(), "the toy must block the nominal view"

    position, direction, theta, hidden = choose_view(points, normals, CAM, scene.caster, SETTINGS)
    assert hidden == 0
    assert theta > 0
    assert theta >= min_theta
    assert theta <= SETTINGS.theta_max_rad + 1e-12
    # a whole number of ring steps
    rings = theta / SETTINGS.theta_step_rad
    assert rings == pytest.approx(round(rings), abs=1e-9)
    assert np.linalg.norm(direction) == pytest.approx(1.0, abs=1e-12)
    # the view is tilted by theta from the segment's mean normal
    _, _, axis = _nominal(points, normals)
    assert math.acos(np.clip(-direction @ axis, -1, 1)) == pytest.approx(theta, abs=1e-9)
    # and its rays really reach every point, which it images in focus
    assert scene.caster.line_of_sight(np.tile(position, (len(points), 1)), points).all()
    assert _sees_all(scene.caster, position, direction, points, normals)
    # the search takes the least tilt: one ring less finds nothing clear
    fewer = OcclusionSettings(
        max_incidence_rad=MAX_INC, theta_max_rad=theta - 0.5 * SETTINGS.theta_step_rad
    )
    assert choose_view(points, normals, CAM, scene.caster, fewer)[3] > 0
    return position, direction, theta


def test_inner_wall_of_a_tube_gets_a_tilted_clear_view(tube):
    p, n = tube.points, tube.normals
    inner = (np.sum(n[:, :2] * p[:, :2], axis=1) < 0) & (np.abs(n[:, 2]) < 1e-9)
    azimuth = np.arctan2(p[:, 1], p[:, 0])
    mask = inner & (np.abs(azimuth) < math.radians(10)) & (np.abs(p[:, 2] - 0.005) < 1.5e-3)
    points, normals = tube.select(mask)
    # the horizontal view crosses the tube: its rays must rise past the far rim (z = 10 mm)
    # within one diameter (20 mm), and rise at most theta + CONE
    need = math.atan((0.010 - points[:, 2].min()) / 0.020) - CONE
    assert math.degrees(need) > 15
    _check_clear_tilted_view(tube, points, normals, need)


def test_deep_pit_wall_gets_a_tilted_clear_view(pit):
    p, n = pit.points, pit.normals
    wall = np.abs(n[:, 0] + 1) < 1e-12  # the wall at x = +10 mm, facing -x
    mask = wall & (np.abs(p[:, 1]) < 2.5e-3) & (p[:, 2] > -0.004) & (p[:, 2] < -0.001)
    points, normals = pit.select(mask)
    # rays must rise past the rim (z = 10 mm) within the pit's diagonal (28.3 mm)
    need = math.atan((0.010 - points[:, 2].min()) / (0.02 * math.sqrt(2))) - CONE
    assert math.degrees(need) > 25
    _check_clear_tilted_view(pit, points, normals, need)


def test_floor_of_a_deep_pit_is_seen_straight_down(pit):
    p, n = pit.points, pit.normals
    mask = (n[:, 2] > 0.5) & (np.hypot(p[:, 0], p[:, 1]) < 3e-3)
    points, normals = pit.select(mask)
    position, direction, theta, hidden = choose_view(points, normals, CAM, pit.caster, SETTINGS)
    assert (theta, hidden) == (0.0, 0)
    np.testing.assert_allclose(direction, [0.0, 0.0, -1.0], atol=1e-12)
    assert position[2] == pytest.approx(-0.01 + CAM.standoff_m, abs=1e-12)  # floor at -10 mm


def test_unoccluded_plate_segment_keeps_its_nominal_view(plate):
    mask = np.hypot(plate.points[:, 0] - 0.01, plate.points[:, 1] - 0.01) < 4e-3
    points, normals = plate.select(mask)
    position, direction, theta, hidden = choose_view(points, normals, CAM, plate.caster, SETTINGS)
    assert theta == 0.0
    assert hidden == 0
    nominal_position, nominal_direction, _ = _nominal(points, normals)
    np.testing.assert_allclose(position, nominal_position, atol=1e-12)
    np.testing.assert_allclose(direction, nominal_direction, atol=1e-12)
    np.testing.assert_allclose(direction, [0.0, 0.0, -1.0], atol=1e-12)
    assert position[2] == pytest.approx(CAM.standoff_m, abs=1e-12)
    assert _sees_all(plate.caster, position, direction, points, normals)


def test_segment_in_a_closed_cavity_reports_every_point_hidden(cavity):
    p, n = cavity.points, cavity.normals
    mask = (np.abs(p[:, 2] + 0.01) < 1e-9) & (n[:, 2] > 0.5) & (np.hypot(p[:, 0], p[:, 1]) < 3e-3)
    points, normals = cavity.select(mask)
    _, _, theta, hidden = choose_view(points, normals, CAM, cavity.caster, SETTINGS)
    assert hidden == len(points)
    assert 0.0 <= theta <= SETTINGS.theta_max_rad


def test_place_views_halves_a_hidden_segment_up_to_max_splits(cavity):
    p, n = cavity.points, cavity.normals
    mask = (np.abs(p[:, 2] + 0.01) < 1e-9) & (n[:, 2] > 0.5) & (np.hypot(p[:, 0], p[:, 1]) < 3e-3)
    members = np.flatnonzero(mask)
    settings = OcclusionSettings(max_incidence_rad=MAX_INC, max_splits=2)
    placed = place_views(p, n, [members], CAM, cavity.caster, settings, seed=0)
    assert len(placed) == 4  # halved twice, every piece still hidden
    np.testing.assert_array_equal(np.sort(np.concatenate([v.members for v in placed])), members)
    assert all(v.hidden == len(v.members) for v in placed)


def test_place_views_keeps_segment_order_and_members(tube, plate):
    p, n = tube.points, tube.normals
    inner = (np.sum(n[:, :2] * p[:, :2], axis=1) < 0) & (np.abs(n[:, 2]) < 1e-9)
    azimuth = np.arctan2(p[:, 1], p[:, 0])
    blocked = np.flatnonzero(
        inner & (np.abs(azimuth) < math.radians(10)) & (np.abs(p[:, 2] - 0.005) < 1.5e-3)
    )
    outer_wall = np.flatnonzero(
        ~inner
        & (np.abs(n[:, 2]) < 1e-9)
        & (np.abs(azimuth - math.pi / 2) < math.radians(8))
        & (np.abs(p[:, 2]) < 2e-3)
    )
    placed = place_views(p, n, [outer_wall, blocked], CAM, tube.caster, SETTINGS, seed=0)
    assert len(placed) == 2
    np.testing.assert_array_equal(placed[0].members, outer_wall)
    np.testing.assert_array_equal(placed[1].members, blocked)
    assert placed[0].theta_rad == 0.0
    assert placed[1].theta_rad > 0.0
    assert [v.hidden for v in placed] == [0, 0]
    for view in placed:
        assert _sees_all(
            tube.caster, view.position, view.direction, p[view.members], n[view.members]
        )
