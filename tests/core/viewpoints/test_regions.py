"""Tests of core.viewpoints.regions: naming six regions around a cube and the visiting order."""

from __future__ import annotations

import numpy as np
import pytest

from common.camera import CameraModel
from core.viewpoints.regions import REGION_AXES, assign_regions, traversal_order

CAM = CameraModel.preset("paper")
D = CAM.standoff_m
HALF = 0.015  # a 30 mm cube
TICKS = (-0.01, 0.0, 0.01)

#: (outward axis, first in-plane axis, second in-plane axis) of each face.
FACES = {
    "top": (np.array([0.0, 0.0, 1.0]), 0, 1),
    "bottom": (np.array([0.0, 0.0, -1.0]), 0, 1),
    "front": (np.array([0.0, -1.0, 0.0]), 0, 2),
    "back": (np.array([0.0, 1.0, 0.0]), 0, 2),
    "right": (np.array([1.0, 0.0, 0.0]), 1, 2),
    "left": (np.array([-1.0, 0.0, 0.0]), 1, 2),
}


def _cube_views() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A 3 x 3 grid of views on each face of the cube, looking at it from the stand-off."""
    positions, directions, names = [], [], []
    for name, (outward, a, b) in FACES.items():
        for u in TICKS:
            for v in TICKS:
                surface = outward * HALF
                surface[a], surface[b] = u, v
                positions.append(surface + outward * D)
                directions.append(-outward)
                names.append(name)
    return np.array(positions), np.array(directions), names


POSITIONS, DIRECTIONS, NAMES = _cube_views()


def test_region_axes_follow_the_convention():
    assert REGION_AXES["top"] == (0.0, 0.0, 1.0)
    assert REGION_AXES["front"] == (0.0, -1.0, 0.0)
    assert REGION_AXES["right"] == (1.0, 0.0, 0.0)
    assert list(REGION_AXES) == ["top", "front", "right", "back", "left", "bottom"]


@pytest.mark.parametrize("seed", range(8))
def test_cube_faces_get_their_six_names(seed):
    regions = assign_regions(POSITIONS, DIRECTIONS, k=6, seed=seed)
    assert sorted(regions.names) == sorted(FACES)
    assert [regions.name_of(i) for i in range(len(NAMES))] == NAMES


def test_region_names_do_not_depend_on_the_view_order():
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(NAMES))
    regions = assign_regions(POSITIONS[perm], DIRECTIONS[perm], k=6, seed=0)
    assert [regions.name_of(i) for i in range(len(perm))] == [NAMES[i] for i in perm]


def test_more_regions_than_axes_get_numbered_names():
    regions = assign_regions(POSITIONS, DIRECTIONS, k=8, seed=0)
    assert len(regions.names) == 8
    assert len(set(regions.names)) == 8
    assert {name.split("-")[0] for name in regions.names} == set(FACES)
    assert all(name in FACES or name.split("-")[1] in {"2", "3"} for name in regions.names)
    # every view still lands in a region named after its own face
    assert [regions.name_of(i).split("-")[0] for i in range(len(NAMES))] == NAMES


def test_fewer_views_than_regions():
    pick = [NAMES.index("top"), NAMES.index("front"), NAMES.index("right")]
    regions = assign_regions(POSITIONS[pick], DIRECTIONS[pick], k=6, seed=0)
    assert [regions.name_of(i) for i in range(3)] == ["top", "front", "right"]


# --- traversal order -----------------------------------------------------------------------

#: For each face: the world axis that is "up" in the viewer's image and the signed axis that
#: is "right" (camera x), for a viewer looking at the face from outside.
UP_RIGHT = {
    "top": (1, (0, +1)),  # looking down, image-up +y: right is +x
    "bottom": (1, (0, -1)),  # looking up, image-up +y: right is -x
    "front": (2, (0, +1)),  # looking along +y: right is +x
    "back": (2, (0, -1)),  # looking along -y: right is -x
    "right": (2, (1, +1)),  # looking along -x: right is +y
    "left": (2, (1, -1)),  # looking along +x: right is -y
}


def test_regions_are_visited_in_axis_order_each_as_one_block():
    regions = assign_regions(POSITIONS, DIRECTIONS, k=6, seed=0)
    order = traversal_order(POSITIONS, DIRECTIONS, regions, band_m=CAM.fov_radius_m)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(NAMES)))
    sequence = [NAMES[i] for i in np.argsort(order)]
    assert sequence == [name for name in REGION_AXES for _ in range(9)]


@pytest.mark.parametrize("face", list(FACES))
def test_within_a_region_bottom_to_top_then_left_to_right(face):
    regions = assign_regions(POSITIONS, DIRECTIONS, k=6, seed=0)
    order = traversal_order(POSITIONS, DIRECTIONS, regions, band_m=CAM.fov_radius_m)
    idx = [i for i in np.argsort(order) if NAMES[i] == face]
    up_axis, (right_axis, sign) = UP_RIGHT[face]
    visited = [
        (round(POSITIONS[i, up_axis], 6), round(sign * POSITIONS[i, right_axis], 6)) for i in idx
    ]
    # heights -10, 0, 10 mm are in different bands of 5.77 mm; within each, left to right
    expected = [(h, r) for h in TICKS for r in TICKS]
    assert visited == expected


def test_views_of_similar_height_go_leftmost_first():
    # front views: (x, z) = (+8 mm, 1 mm), (-8 mm, 4 mm) share the band [0, 5.77) mm, so the
    # left one goes first though higher; (0, 7 mm) is in the next band, (20 mm, -1 mm) below
    xz = np.array([[0.008, 0.001], [-0.008, 0.004], [0.0, 0.007], [0.02, -0.001]])
    positions = np.column_stack([xz[:, 0], np.full(4, -HALF - D), xz[:, 1]])
    directions = np.tile([0.0, 1.0, 0.0], (4, 1))
    regions = assign_regions(positions, directions, k=1, seed=0)
    assert regions.names == ["front"]
    order = traversal_order(positions, directions, regions, band_m=CAM.fov_radius_m)
    np.testing.assert_array_equal(order, [2, 1, 3, 0])


def test_traversal_order_of_one_view():
    regions = assign_regions(POSITIONS[:1], DIRECTIONS[:1], k=6, seed=0)
    order = traversal_order(POSITIONS[:1], DIRECTIONS[:1], regions, band_m=CAM.fov_radius_m)
    np.testing.assert_array_equal(order, [0])
