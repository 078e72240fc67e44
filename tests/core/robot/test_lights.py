"""The LED ring: its layout, pattern metadata, the irradiance model by hand, adaptive patterns on a
curved segment of the hollow cylinder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.imaging import view_masks
from common.sampling import uniform_sample
from core.robot.cell import camera_pose
from core.robot.lights import (
    LedPattern,
    LedRing,
    adaptive_pattern,
    glare_mask,
    irradiance,
    irradiance_cv,
    irradiance_matrix,
    irradiance_vector,
    led_ring,
)
from core.robot.render import to_camera
from core.shapes import hollow_cylinder

CAMERA = CameraModel.preset("paper")


def test_default_ring_aims_every_led_at_the_focal_point() -> None:
    ring = led_ring()
    assert ring.count == 384
    radii = np.hypot(ring.positions_m[:, 0], ring.positions_m[:, 1])
    np.testing.assert_allclose(np.unique(radii.round(6)), [0.040, 0.055, 0.070, 0.085])
    np.testing.assert_allclose(ring.positions_m[:, 2], 0.0)
    # each axis, followed from its LED, crosses the optical axis 0.28 m out
    t = -ring.positions_m[:, 0] / ring.axes[:, 0]
    np.testing.assert_allclose(
        ring.positions_m + t[:, None] * ring.axes, [[0, 0, 0.28]] * 384, atol=1e-12
    )
    # intensity halves 20° off axis
    assert math.cos(math.radians(20)) ** ring.exponent == pytest.approx(0.5)
    custom = led_ring(per_ring=(8, 16), radii_m=(0.02, 0.03), tilt_deg=(0.0, 10.0))
    assert custom.count == 24 and np.allclose(custom.axes[:8], [0, 0, 1])


def test_pattern_metadata_round_trips() -> None:
    rng = np.random.default_rng(0)
    levels = np.repeat(rng.integers(0, 256, 40), rng.integers(1, 20, 40))
    pattern = LedPattern(levels)
    assert LedPattern.from_metadata(pattern.to_metadata()).levels.tolist() == levels.tolist()
    assert LedPattern.uniform(384).to_metadata() == "255*384"
    with pytest.raises(ValueError, match="0–255"):
        LedPattern(np.array([0, 256]))
    with pytest.raises(ValueError, match="level\\*count"):
        LedPattern.from_metadata("255x384")


def test_irradiance_of_one_led_by_hand() -> None:
    """One LED 0.1 m off the axis, aimed along +z, lighting a point 0.3 m out facing it."""
    ring = LedRing(np.array([[0.1, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]), 2.0, 0.5)
    point = np.array([[0.0, 0.0, 0.3]])
    normal = np.array([[0.0, 0.0, -1.0]])
    r = math.hypot(0.1, 0.3)
    cos = 0.3 / r  # emission angle and incidence angle are equal here
    expected = 0.5 * cos**2 * cos / r**2
    assert irradiance_matrix(ring, point, normal)[0, 0] == pytest.approx(expected)
    assert irradiance(ring, LedPattern(np.array([51])), point, normal)[0] == pytest.approx(
        expected * 0.2
    )
    # a surface turned away gets nothing
    assert irradiance_matrix(ring, point, -normal)[0, 0] == 0.0


def test_vector_irradiance_agrees_with_irradiance() -> None:
    ring = led_ring()
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.006, 0.006, (50, 2)), rng.uniform(0.27, 0.29, 50)])
    tilt = rng.uniform(-0.5, 0.5, (50, 2))
    normals = np.column_stack([tilt, -np.ones(50)])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    pattern = LedPattern(rng.integers(0, 256, 384))
    np.testing.assert_allclose(
        np.sum(normals * irradiance_vector(ring, pattern, points), axis=1),
        irradiance(ring, pattern, points, normals),
        rtol=1e-10,
    )


def cylinder_segment(elevation_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The points of the hollow cylinder's outer wall a camera sees from ``elevation_deg`` above
    the horizontal: a curved segment, in the camera frame."""
    mesh = hollow_cylinder()
    elevation = math.radians(elevation_deg)
    direction = np.array([-math.cos(elevation), 0.0, -math.sin(elevation)])
    focus = np.array([0.0375, 0.0, 0.025])
    position = focus - CAMERA.standoff_m * direction
    pose = camera_pose(position, direction, [0.0, 0.0, 1.0])
    sample = uniform_sample(mesh, 5e6, seed=0)
    imaged = view_masks(
        position[None],
        direction[None],
        sample.points,
        sample.normals,
        CAMERA,
        max_incidence_rad=math.radians(60),
    ).imaged[0]
    points, normals = to_camera(pose, sample.points[imaged], sample.normals[imaged])
    assert normals is not None and len(points) > 200
    assert np.ptp(normals[:, 0]) > 0.2, np.ptp(normals, axis=0)  # curved across the image
    return points, normals


def test_adaptive_pattern_lights_the_segment_more_evenly() -> None:
    points, normals = cylinder_segment(30.0)
    ring = led_ring()
    all_on = LedPattern.uniform(ring.count)
    pattern = adaptive_pattern(ring, points, normals)
    cv_all, cv_adaptive = (irradiance_cv(ring, p, points, normals) for p in (all_on, pattern))
    assert cv_adaptive < 0.9 * cv_all  # 1.0 % against 1.26 % all on
    assert pattern.levels.max() == 255
    # bright enough to use: at least a third of the full ring's light
    ratio = (
        irradiance(ring, pattern, points, normals).mean()
        / irradiance(ring, all_on, points, normals).mean()
    )
    assert ratio > 1 / 3


def test_adaptive_pattern_leaves_out_the_leds_that_glare() -> None:
    """Seen head on, the wall's curvature mirrors part of the ring into the lens."""
    points, normals = cylinder_segment(0.0)
    ring = led_ring()
    glare = glare_mask(ring, points, normals).any(axis=0)
    assert 0 < glare.sum() < ring.count
    pattern = adaptive_pattern(ring, points, normals)
    assert (pattern.levels > 0).any() and not (glare & (pattern.levels > 0)).any()
    # a wider specular lobe rules out more of the ring
    assert glare_mask(ring, points, normals, glare_half_angle_deg=10.0).any(axis=0).sum() > (
        glare.sum()
    )
