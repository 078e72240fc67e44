"""The simulated camera against geometry worked out by hand: a tilted checkerboard plate (depth,
DOF band, defocus) and the hollow cylinder (the near wall hides the far one)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.camera import CameraModel
from common.mesh import InspectionMesh, mesh_from_arrays
from core.robot.cell import camera_pose
from core.robot.lights import LedPattern, led_ring
from core.robot.render import (
    Intrinsics,
    Render,
    circle_of_confusion_m,
    effective_f_number,
    image_geometry,
    render,
)
from core.shapes import hollow_cylinder

CAMERA = CameraModel.preset("paper")
TILT = math.radians(45.0)
SQUARE_M = 1e-3
IDENTITY = np.eye(4)  # camera frame = part frame: the camera at the origin looking along +z


def tilted_plate(tilt: float, half_m: float = 0.012) -> tuple[InspectionMesh, np.ndarray]:
    """A square plate through (0, 0, standoff), turned by ``tilt`` about x so that its depth grows
    with image y: z = standoff + y·tan(tilt). A 1 mm checkerboard of faces, and its reflectance."""
    n = round(2 * half_m / SQUARE_M)
    s = np.linspace(-half_m, half_m, n + 1)
    gs, gt = np.meshgrid(s, s, indexing="ij")
    vertices = np.column_stack(
        [gs.ravel(), gt.ravel() * math.cos(tilt), CAMERA.standoff_m + gt.ravel() * math.sin(tilt)]
    )
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + n + 1, a + n + 2, a + 1
    # wound so the normals face the camera, (0, sin, -cos)
    faces = np.vstack([np.column_stack([a, d, c]), np.column_stack([a, c, b])])
    checker = ((i + j) % 2).ravel()
    reflectance = np.concatenate([0.2 + 0.7 * checker, 0.2 + 0.7 * checker])
    return mesh_from_arrays(vertices, faces, units="m", name="plate"), reflectance


def analytic_depth(k: Intrinsics, tilt: float) -> np.ndarray:
    """(h,) depth of each image row on the tilted plane: z = d_f / (1 - y/z · tan)."""
    slope = (np.arange(k.height_px) - k.cy_px) / k.focal_px
    return CAMERA.standoff_m / (1 - slope * math.tan(tilt))


@pytest.fixture(scope="module")
def plate() -> tuple[InspectionMesh, np.ndarray]:
    return tilted_plate(TILT)


def gradient_energy(image: np.ndarray) -> np.ndarray:
    """(h, w) squared image gradient."""
    gy, gx = np.gradient(image.astype(np.float64))
    return gx**2 + gy**2


def test_intrinsics_span_the_real_roi() -> None:
    for px in (128, 256, 1024):
        k = Intrinsics.for_camera(CAMERA, px)
        # the image's width on the focal plane is the camera's footprint, whatever the resolution
        assert px * CAMERA.standoff_m / k.focal_px == pytest.approx(CAMERA.footprint_m[0])
    assert Intrinsics.for_camera(CAMERA, 1024).pixel_pitch_m == pytest.approx(CAMERA.pixel_pitch_m)


def test_depth_map_is_the_plane(plate: tuple[InspectionMesh, np.ndarray]) -> None:
    mesh, _ = plate
    frame = image_geometry(mesh, CAMERA, IDENTITY)
    k = frame.intrinsics
    assert frame.hit.all()
    expected = np.broadcast_to(analytic_depth(k, TILT)[:, None], frame.depth_m.shape)
    np.testing.assert_allclose(frame.depth_m, expected, atol=2e-6)
    # hit points lie on their rays, at the depth reported
    np.testing.assert_allclose(frame.points_m[..., 2], frame.depth_m, atol=2e-6)
    np.testing.assert_allclose(frame.cos_incidence, math.cos(TILT), atol=0.03)


def test_in_focus_band_is_the_dof_band(plate: tuple[InspectionMesh, np.ndarray]) -> None:
    mesh, _ = plate
    frame = image_geometry(mesh, CAMERA, IDENTITY)
    k = frame.intrinsics
    z = analytic_depth(k, TILT)
    expected_rows = np.abs(z - CAMERA.standoff_m) <= CAMERA.dof_m / 2
    rows = frame.in_focus.all(axis=1)
    assert not (frame.in_focus.any(axis=1) & ~rows).any(), "a row partly in focus"
    np.testing.assert_array_equal(rows, expected_rows)
    # the band's location and width from the geometry: rows where y/z·tan = 1 - d_f/(d_f ± DOF/2)
    half = CAMERA.dof_m / 2
    first = k.cy_px + k.focal_px * (1 - CAMERA.standoff_m / (CAMERA.standoff_m - half)) / math.tan(
        TILT
    )
    last = k.cy_px + k.focal_px * (1 - CAMERA.standoff_m / (CAMERA.standoff_m + half)) / math.tan(
        TILT
    )
    in_rows = np.flatnonzero(rows)
    assert in_rows[0] == math.ceil(first) and in_rows[-1] == math.floor(last)
    # about DOF / tan(tilt) of plate height, seen at the focal plane's scale
    width_m = (last - first) * CAMERA.standoff_m / k.focal_px
    assert width_m == pytest.approx(CAMERA.dof_m / math.tan(TILT), rel=0.01)


def test_incidence_limit_empties_the_mask() -> None:
    mesh, _ = tilted_plate(math.radians(65.0), half_m=0.02)
    frame = image_geometry(mesh, CAMERA, IDENTITY)
    assert frame.hit.all() and not frame.in_focus.any()


def test_circle_of_confusion_is_the_acceptable_one_at_the_dof_edge() -> None:
    d_f = CAMERA.standoff_m
    edge = circle_of_confusion_m(CAMERA, [d_f - CAMERA.dof_m / 2, d_f, d_f + CAMERA.dof_m / 2], d_f)
    c0 = CAMERA.pixel_pitch_m
    np.testing.assert_allclose(edge, [c0 * d_f / (d_f - 0.002), 0.0, c0 * d_f / (d_f + 0.002)])
    # the same from the thin lens itself: c = A·|d − d_f|/d · f/(d_f − f)
    m = CAMERA.magnification
    f = d_f * m / (1 + m)
    aperture = f / effective_f_number(CAMERA)
    d = d_f + 0.006
    assert circle_of_confusion_m(CAMERA, d, d_f) == pytest.approx(
        aperture * (d - d_f) / d * f / (d_f - f), rel=0.02
    )


def test_blur_grows_away_from_the_focal_plane() -> None:
    """Tilted 60°, the plate's depth spans ±10 mm: up to 5 px of blur at 512 px."""
    mesh, reflectance = tilted_plate(math.radians(60.0), half_m=0.016)
    ring, pattern = led_ring(), LedPattern.uniform(384)
    shots: list[Render] = [
        render(
            mesh,
            CAMERA,
            IDENTITY,
            ring,
            pattern,
            reflectance=reflectance,
            resolution_px=512,
            defocus=blurred,
        )
        for blurred in (False, True)
    ]
    sharp, blurred = (gradient_energy(s.image) for s in shots)
    coc = shots[1].coc_px
    bands = np.array_split(np.arange(coc.shape[0]), 8)
    # sharpness kept per band, ordered from the focal plane outward on either side
    kept = np.array([blurred[b].sum() / sharp[b].sum() for b in bands])
    band_coc = np.array([coc[b].mean() for b in bands])
    order = np.argsort(band_coc)
    assert kept[order[0]] > 0.95  # the band through the focal plane stays sharp
    assert kept[order[-1]] < 0.7 * kept[order[0]], (band_coc[order], kept[order])
    assert np.all(np.diff(kept[order]) < 0.02), (band_coc[order], kept[order])
    # the checkerboard itself is rendered: two grey levels under the ring
    assert shots[0].image.max() > 2.5 * shots[0].image[shots[0].frame.hit].min()


def test_near_wall_hides_the_far_wall() -> None:
    """Looking across the tube: every pixel sees the near outer wall, none the far wall."""
    mesh = hollow_cylinder()
    x_camera = 0.0375 + CAMERA.standoff_m
    pose = camera_pose([x_camera, 0.0, 0.025], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    frame = image_geometry(mesh, CAMERA, pose)
    assert frame.hit.all()
    hit_x = frame.points_m[..., 0]
    assert hit_x.min() > 0.0375 - 0.002  # the near outer wall, not the far wall at x < 0
    # depth = distance to the (128-sided) outer cylinder along each ray, within its sagitta
    radius = np.hypot(hit_x, frame.points_m[..., 1])
    np.testing.assert_allclose(radius, 0.0375, atol=0.0375 * (1 - math.cos(math.pi / 128)) + 2e-6)
    normals = mesh.face_normals[frame.face_ids]
    assert (normals[..., 0] > 0.9).all()  # faces turned toward the camera
    assert frame.in_focus[128, 128]
