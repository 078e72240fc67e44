"""Inspection cell: camera frames, rigid transforms and the part's setups on the fixture."""

from __future__ import annotations

import numpy as np
import pytest

from core.robot.cell import Cell, Setup, camera_pose, rot_z


def test_camera_pose_is_orthonormal_with_z_along_direction():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(20, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    up = np.cross(d, rng.normal(size=(20, 3)))
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    p = rng.normal(size=(20, 3))
    t = camera_pose(p, d, up)
    r = t[:, :3, :3]
    np.testing.assert_allclose(
        np.swapaxes(r, 1, 2) @ r, np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(r[:, :, 2], d, atol=1e-12)
    np.testing.assert_allclose(r[:, :, 1], -up, atol=1e-12)
    np.testing.assert_allclose(t[:, :3, 3], p)
    np.testing.assert_array_equal(t[:, 3], np.broadcast_to([0, 0, 0, 1], (20, 4)))


def test_camera_pose_by_hand():
    # looking down -z with image up = +x: y = -x, x = y × z = (-x) × (-z) = -y
    t = camera_pose((1, 2, 3), (0, 0, -1), (1, 0, 0))
    np.testing.assert_allclose(t[:3, :3], [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-15)


def test_camera_pose_rejects_up_parallel_to_direction():
    with pytest.raises(ValueError, match="parallel"):
        camera_pose((0, 0, 0), (0, 0, 1), (0, 0, 2))


def test_cell_rejects_non_rigid_transform():
    with pytest.raises(ValueError, match="rigid"):
        Cell(fixture=np.diag([2.0, 1.0, 1.0, 1.0]))


# --------------------------------------------------------------------------------------------
# setups: the part upright, then turned over onto its top face


def test_flipped_seat_rests_the_top_face_on_the_fixture():
    seat = Setup.flipped(0.05).seat
    # part-frame points → fixture frame: the top (z = 0.05) lands on z = 0, the bottom on top
    pts = np.array([[0.0, 0.0, 0.05, 1.0], [0.0, 0.0, 0.0, 1.0], [0.01, 0.02, 0.05, 1.0]])
    np.testing.assert_allclose(
        pts @ seat.T, [[0, 0, 0, 1], [0, 0, 0.05, 1], [0.01, -0.02, 0, 1]], atol=1e-15
    )
    np.testing.assert_allclose(np.linalg.det(seat[:3, :3]), 1.0)
    np.testing.assert_array_equal(Setup.upright().seat, np.eye(4))
    with pytest.raises(ValueError, match="part_height_m"):
        Setup.flipped(0.0)


def test_with_flip_appends_the_flipped_setup_and_keeps_the_rest():
    cell = Cell.with_turntable(4)
    assert [u.name for u in cell.setups] == ["upright"]
    flip = cell.with_flip(0.05)
    assert [u.name for u in flip.setups] == ["upright", "flipped"]
    assert flip.turntable_angles_rad == cell.turntable_angles_rad
    np.testing.assert_array_equal(flip.fixture, cell.fixture)
    np.testing.assert_allclose(
        flip.base_to_part(0.3, 1), cell.fixture @ rot_z(0.3) @ Setup.flipped(0.05).seat
    )
    with pytest.raises(ValueError, match="distinct names"):
        flip.with_flip(0.05)


def test_the_fixture_body_stays_clear_of_the_part_in_both_seats():
    from core.robot.collision import CollisionScene
    from core.shapes import hollow_cylinder

    mesh = hollow_cylinder()
    cell = Cell().with_flip(float(mesh.bounds[1, 2]))
    scene = CollisionScene.for_cell(cell, mesh)
    # the 60 mm pedestal sits inside the tube's 69 mm bore: 4.5 mm radial gap either way up
    np.testing.assert_allclose(scene.seat_clearance_m, [0.0045, 0.0045], atol=1e-6)
    # and each seat puts the tube on z ∈ [0, 0.05] of the fixture frame
    for u in cell.setups:
        z = mesh.vertices @ u.seat[:3, :3].T[:, 2] + u.seat[2, 3]
        assert z.min() == pytest.approx(0.0, abs=1e-12) and z.max() == pytest.approx(0.05)
    # a seat that sinks the part into the pedestal is reported as such
    low = np.eye(4)
    low[2, 3] = -0.01
    sunk = Cell(setups=(Setup("sunk", low),))
    bore_free = CollisionScene.for_cell(sunk, hollow_cylinder(wall_m=0.0375 - 0.01))
    assert bore_free.seat_clearance_m[0] < 0
