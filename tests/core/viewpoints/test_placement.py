"""Tests of core.viewpoints.placement.up_vectors: the camera roll of each view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.viewpoints.placement import VERTICAL_COS, up_vectors


def test_horizontal_views_have_world_z_up():
    directions = np.array([[1.0, 0, 0], [0, -1.0, 0], [-0.6, 0.8, 0]])
    np.testing.assert_allclose(up_vectors(directions), np.tile([0, 0, 1.0], (3, 1)), atol=1e-15)


def test_vertical_views_have_world_y_up():
    directions = np.array([[0, 0, -1.0], [0, 0, 1.0]])
    np.testing.assert_allclose(up_vectors(directions), np.tile([0, 1.0, 0], (2, 1)), atol=1e-15)


def test_tilted_view_has_z_made_orthogonal():
    # looking 30° below the horizon along +x: up is z tilted back by 30° toward +x
    a = math.radians(30)
    up = up_vectors(np.array([[math.cos(a), 0.0, -math.sin(a)]]))[0]
    np.testing.assert_allclose(up, [math.sin(a), 0.0, math.cos(a)], atol=1e-15)


def test_the_switch_to_y_happens_at_the_vertical_threshold():
    below = math.acos(VERTICAL_COS) + 1e-6  # |d_z| just under 0.9
    above = math.acos(VERTICAL_COS) - 1e-6
    up_below = up_vectors(np.array([[math.sin(below), 0.0, -math.cos(below)]]))[0]
    up_above = up_vectors(np.array([[math.sin(above), 0.0, -math.cos(above)]]))[0]
    assert up_below[1] == pytest.approx(0.0, abs=1e-15)  # from z: in the x-z plane
    np.testing.assert_allclose(up_above, [0.0, 1.0, 0.0], atol=1e-15)  # y is already orthogonal


def test_up_is_unit_and_orthogonal_for_any_direction():
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    up = up_vectors(directions)
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(up * directions, axis=1), 0.0, atol=1e-12)
    # and the roll keeps the image upright: up never points down, for views off the vertical
    side = np.abs(directions[:, 2]) < VERTICAL_COS
    assert np.all(up[side, 2] > 0)
