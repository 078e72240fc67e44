"""Tests of common.raycast: line of sight and first hits against a unit cube (metres)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from common.mesh import mesh_from_arrays
from common.raycast import HIT_TOLERANCE_M, RayCaster


def _cube(size: float = 1.0, centre=(0.0, 0.0, 0.0)):
    box = trimesh.creation.box(extents=(size, size, size))
    return mesh_from_arrays(box.vertices + np.asarray(centre), box.faces, units="m", name="cube")


@pytest.fixture(scope="module")
def cube():
    return _cube()


@pytest.fixture(scope="module")
def caster(cube):
    return RayCaster.for_mesh(cube)


def test_first_hit_distance_to_the_near_face(caster):
    origins = np.array([[0.0, 0.0, 5.0], [3.0, 0.2, -0.1], [0.0, 0.0, 5.0], [0.0, 0.0, 0.0]])
    directions = np.array([[0, 0, -1.0], [-1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    dist = caster.first_hit_distance(origins, directions)
    # float32 inside: exact for these distances to well under a micrometre
    np.testing.assert_allclose(dist[:2], [4.5, 2.5], atol=1e-6)
    assert dist[2] == np.inf  # pointing away
    np.testing.assert_allclose(dist[3], 0.5, atol=1e-6)  # from inside, the wall at x = 0.5


def test_first_hit_distance_of_no_rays(caster):
    assert caster.first_hit_distance(np.empty((0, 3)), np.empty((0, 3))).shape == (0,)


def test_line_of_sight_to_the_near_and_far_faces(caster):
    eye = np.array([0.0, 0.0, 5.0])
    targets = np.array(
        [
            [0.0, 0.0, 0.5],  # top face, facing the eye
            [0.3, -0.2, 0.5],  # top face, off centre
            [0.0, 0.0, -0.5],  # bottom face, behind the cube
            [0.5, 0.0, 0.0],  # side face: the ray from above enters the top first
            [0.0, 0.0, 1.0],  # above the cube: nothing between
        ]
    )
    seen = caster.line_of_sight(np.tile(eye, (len(targets), 1)), targets)
    np.testing.assert_array_equal(seen, [True, True, False, False, True])


def test_line_of_sight_grazing_past_an_edge(caster):
    # from (2, 0, 2) to the side face point (0.5, 0, -0.4): the segment crosses x = 0.5 only at
    # the target, and the top plane z = 0.5 at x = 1.0625 > 0.5, outside the cube
    assert caster.line_of_sight(np.array([[2.0, 0.0, 2.0]]), np.array([[0.5, 0.0, -0.4]]))[0]
    # to the bottom face point (0, 0, -0.5) the same eye's ray passes through the cube
    assert not caster.line_of_sight(np.array([[2.0, 0.0, 2.0]]), np.array([[0.0, 0.0, -0.5]]))[0]


def test_blocked_segments_end_where_they_say(caster):
    # from above the top face (z = 0.5) straight down: segments stopping short of it are clear,
    # those reaching it or crossing the cube are blocked; sideways past the cube, clear
    origins = np.tile([0.0, 0.0, 2.0], (4, 1))
    segments = np.array([[0, 0, -1.49], [0, 0, -1.51], [0, 0, -4.0], [0.0, 3.0, 0.0]])
    np.testing.assert_array_equal(caster.blocked(origins, segments), [False, True, True, False])
    assert caster.blocked(np.empty((0, 3)), np.empty((0, 3))).shape == (0,)


def test_hit_tolerance_decides_points_just_behind_a_face(caster):
    eye = np.array([[0.0, 0.0, 5.0]])
    below_top = 0.5 - 0.5 * HIT_TOLERANCE_M
    far_below_top = 0.5 - 10 * HIT_TOLERANCE_M
    assert caster.line_of_sight(eye, np.array([[0.0, 0.0, below_top]]))[0]
    assert not caster.line_of_sight(eye, np.array([[0.0, 0.0, far_below_top]]))[0]


def test_closest_faces_are_on_the_nearest_side(cube, caster):
    points = np.array([[0.0, 0.0, 0.6], [0.0, 0.0, -0.7], [0.8, 0.1, 0.0], [0.1, -0.9, 0.2]])
    faces = caster.closest_faces(points)
    np.testing.assert_allclose(
        cube.face_normals[faces], [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0]], atol=1e-12
    )


def test_a_part_far_from_the_origin_keeps_micrometre_precision():
    # a 20 mm cube 100 m away: float32 alone has a 7.6 µm step there; the caster recentres
    centre = np.array([100.0, -100.0, 100.0])
    caster = RayCaster.for_mesh(_cube(0.02, centre))
    eye = centre + np.array([0.0, 0.0, 0.28])
    dist = caster.first_hit_distance(eye[None], np.array([[0.0, 0.0, -1.0]]))
    assert dist[0] == pytest.approx(0.27, abs=1e-6)
    near = centre + np.array([0.004, 0.003, 0.01])
    far = centre + np.array([0.004, 0.003, -0.01])
    seen = caster.line_of_sight(np.tile(eye, (2, 1)), np.stack([near, far]))
    np.testing.assert_array_equal(seen, [True, False])
