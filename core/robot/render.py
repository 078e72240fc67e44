"""The simulated inspection camera's image formation: ray-cast geometry, LED shading, defocus.

Projection
----------
A pinhole at the camera centre with the real focal geometry, the same perspective cone the
planner's imaging predicate (`common.imaging.view_masks`) assumes. The thin lens that gives the
camera's magnification m at its stand-off s has focal length f = s·m/(1 + m) and image distance
v = m·s (paper camera: f = 70 mm, v = 93.3 mm); the pinhole sits at the lens, v from the
sensor. A render of ``resolution_px`` columns spans the real ROI: its pixel pitch on the sensor
is the sensor pitch × ROI width / ``resolution_px`` (4 × 3.76 µm at the default 256 px for the
paper camera's 1024 px ROI), so its focal length in pixels is v / that pitch. Pixel centres
have integer coordinates (OpenCV); the principal point is the image centre.

Frames
------
Camera poses are 4 × 4 transforms from the camera's optical frame to the part frame, OpenCV
convention: z along the optical axis toward the part, x image right, y image down (a plan
viewpoint's ``up`` is −y; `viewpoint_pose` builds it). Depth is the distance along the optical
axis (z), as in `common.imaging`.

Defocus
-------
Thin lens, focused at d_f, aperture diameter A = f/N: an object point at depth d blurs to a
circle on the sensor of diameter c = A·|d − d_f|/d · f/(d_f − f) = A·m·|d − d_f|/d. With the
close-up depth of field DOF = 2·N·c₀·(1 + m)/m² that `CameraModel` uses, this is
c = c₀ · |d − d_f|/(DOF/2) · d_f/d: exactly the acceptable circle c₀ at the edge of the depth of
field. c₀ is the camera's ``coc_mm`` when given; a camera described by ``dof_mm`` alone (the
paper's) is taken to be sharp to one sensor pixel at the DOF edge, c₀ = pixel pitch, which
makes its working f-number N = DOF·m²/(2·c₀·(1 + m)) = 44 (see `effective_f_number`). The blur
is a Gaussian of σ = c/(2√2), the standard deviation of a uniform disc of diameter c, applied
per pixel by blending between a few pre-blurred copies of the image (gather, not scatter:
a sharp edge in front of a blurred background does not spill onto it).

Shading
-------
Lambertian: grey = 255 · ρ · (E/E_full + ambient), E the LED ring's irradiance
(`core.robot.lights.irradiance`), ρ a per-face reflectance, E_full by default
1.25 × the full ring's irradiance on a surface facing the camera at the focal point (so white
under the full ring reads 204 + ambient). One ray per pixel, no anti-aliasing, no shadows from
the LEDs, no specular term.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.camera import CameraModel
from common.raycast import RayCaster
from core.robot.lights import (
    LedPattern,
    LedRing,
    irradiance_vector,
    reference_irradiance,
)

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from common.models import Viewpoint

__all__ = [
    "DEFAULT_RESOLUTION_PX",
    "Frame",
    "Intrinsics",
    "Render",
    "acceptable_coc_m",
    "circle_of_confusion_m",
    "effective_f_number",
    "image_geometry",
    "render",
    "to_camera",
    "viewpoint_pose",
]

#: Columns of a render by default; rows follow the ROI's aspect (256 × 256 for the paper camera).
DEFAULT_RESOLUTION_PX = 256
#: Incidence limit of the in-focus mask by default: the plan settings' 60°.
DEFAULT_MAX_INCIDENCE_RAD = math.radians(60.0)
#: Gaussian σ (render pixels) of the pre-blurred copies the defocus blends between.
_SIGMA_LEVELS_PX = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)
#: Full-scale irradiance over the full ring's at the focal point, by default.
_HEADROOM = 1.25
#: Nodes across the image, and the largest depth step (m), of the grid the LED ring's vector
#: irradiance is interpolated on (relative error below 1e-3 at the paper camera's stand-off).
_FIELD_NODES = 9
_FIELD_DEPTH_STEP_M = 2e-3


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a render; pixel centres at integer coordinates."""

    width_px: int
    height_px: int
    #: Focal length in render pixels.
    focal_px: float
    #: Principal point (pixels), the image centre.
    cx_px: float
    cy_px: float
    #: Pitch of one render pixel on the sensor (m).
    pixel_pitch_m: float

    @classmethod
    def for_camera(
        cls, camera: CameraModel, resolution_px: int = DEFAULT_RESOLUTION_PX
    ) -> Intrinsics:
        """Intrinsics of a ``resolution_px``-column render spanning ``camera``'s ROI.

        Examples
        --------
        >>> k = Intrinsics.for_camera(CameraModel.preset("paper"))
        >>> k.width_px, k.height_px, round(k.focal_px)
        (256, 256, 6212)
        """
        if resolution_px < 2:
            raise ValueError(f"resolution_px must be at least 2, got {resolution_px}")
        height = max(2, round(resolution_px * camera.roi_height_px / camera.roi_width_px))
        pitch = camera.pixel_pitch_m * camera.roi_width_px / resolution_px
        return cls(
            width_px=resolution_px,
            height_px=height,
            focal_px=camera.magnification * camera.standoff_m / pitch,
            cx_px=(resolution_px - 1) / 2,
            cy_px=(height - 1) / 2,
            pixel_pitch_m=pitch,
        )

    def rays(self) -> NDArray[np.float64]:
        """(h·w, 3) unit ray directions through the pixel centres, camera frame, row-major.

        Computed once per intrinsics and shared (read-only), as every capture of a plan uses them.
        """
        return _rays(self)

    def project(self, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, 2) pixel coordinates (u right, v down) of camera-frame points with z > 0."""
        z = points_cam[:, 2]
        return np.column_stack(
            [
                self.focal_px * points_cam[:, 0] / z + self.cx_px,
                self.focal_px * points_cam[:, 1] / z + self.cy_px,
            ]
        )

    @property
    def half_diagonal(self) -> float:
        """Tangent of the angle between the optical axis and the ray to an image corner."""
        return math.hypot(self.cx_px + 0.5, self.cy_px + 0.5) / self.focal_px


@dataclass(frozen=True, eq=False)
class Frame:
    """What one capture sees: per-pixel geometry and the in-focus mask, arrays (h, w)."""

    #: (4, 4) camera optical frame → part frame.
    pose: NDArray[np.float64]
    intrinsics: Intrinsics
    focus_distance_m: float
    dof_m: float
    depth_m: NDArray[np.float32]  # (h, w), metres along the optical axis; NaN where no surface
    face_ids: NDArray[np.int64]  # (h, w), triangle hit; -1 where no surface
    points_m: NDArray[np.float64]  # (h, w, 3), hit points in the part frame; NaN where none
    #: (h, w) cosine of the angle between the hit face's normal and the ray back to the camera.
    cos_incidence: NDArray[np.float32]
    #: (h, w) surface hit, depth within ±DOF/2 of the focus, incidence within the limit.
    in_focus: NDArray[np.bool_]

    @property
    def hit(self) -> NDArray[np.bool_]:
        """(h, w) whether each pixel sees the part."""
        return self.face_ids >= 0


@dataclass(frozen=True, eq=False)
class Render:
    """A rendered capture: the grey image and the geometry and lighting it came from."""

    frame: Frame
    image: NDArray[np.uint8]  # (h, w), grey level
    #: (h, w) diameter of the circle of confusion, render pixels (0 where no surface).
    coc_px: NDArray[np.float32]
    pattern: LedPattern


def viewpoint_pose(viewpoint: Viewpoint) -> NDArray[np.float64]:
    """(4, 4) optical-frame pose of a plan viewpoint (z = direction, y = −up)."""
    from core.robot.cell import camera_pose

    return camera_pose(viewpoint.position, viewpoint.direction, viewpoint.up)


def to_camera(
    pose: ArrayLike, points: ArrayLike, normals: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Part-frame points (m) and, if given, unit normals expressed in the camera's frame."""
    t = _check_pose(pose)
    rot, origin = t[:3, :3], t[:3, 3]
    p = (np.asarray(points, dtype=np.float64) - origin) @ rot
    n = None if normals is None else np.asarray(normals, dtype=np.float64) @ rot
    return p, n


def acceptable_coc_m(camera: CameraModel) -> float:
    """Circle of confusion (m, on the sensor) at the edge of the depth of field.

    The camera's ``coc_mm`` when given, otherwise one sensor pixel (see the module docstring).
    """
    return camera.coc_mm * 1e-3 if camera.coc_mm is not None else camera.pixel_pitch_m


def effective_f_number(camera: CameraModel) -> float:
    """The f-number N with which the thin-lens DOF formula gives the camera's depth of field.

    Examples
    --------
    >>> round(effective_f_number(CameraModel.preset("paper")), 1)
    44.4
    """
    if camera.f_number is not None and camera.dof_mm is None:
        return camera.f_number
    m = camera.magnification
    return camera.dof_m * m**2 / (2 * acceptable_coc_m(camera) * (1 + m))


def circle_of_confusion_m(
    camera: CameraModel, depth_m: ArrayLike, focus_distance_m: float
) -> NDArray[np.float64]:
    """Blur-circle diameter (m, on the sensor) of points at ``depth_m`` with focus at
    ``focus_distance_m``: c₀ · |d − d_f|/(DOF/2) · d_f/d (module docstring)."""
    d = np.asarray(depth_m, dtype=np.float64)
    return (
        acceptable_coc_m(camera)
        * np.abs(d - focus_distance_m)
        / (camera.dof_m / 2)
        * (focus_distance_m / d)
    )


def image_geometry(
    mesh: InspectionMesh,
    camera: CameraModel,
    pose: ArrayLike,
    *,
    caster: RayCaster | None = None,
    resolution_px: int = DEFAULT_RESOLUTION_PX,
    focus_distance_m: float | None = None,
    max_incidence_rad: float = DEFAULT_MAX_INCIDENCE_RAD,
) -> Frame:
    """Cast one ray per pixel from the camera at ``pose``: depth, hits and the in-focus mask.

    Parameters
    ----------
    mesh : InspectionMesh
        The part, metres.
    camera : CameraModel
    pose : (4, 4) float
        Camera optical frame → part frame (see the module docstring).
    caster : RayCaster, optional
        Built over ``mesh``; pass one to reuse it across captures.
    resolution_px : int
        Columns of the render; rows follow the ROI's aspect.
    focus_distance_m : float, metres, optional
        Focal-plane distance; the camera's stand-off by default.
    max_incidence_rad : float, radians
        Incidence limit of the in-focus mask.

    Returns
    -------
    Frame
    """
    t = _check_pose(pose)
    focus = camera.standoff_m if focus_distance_m is None else float(focus_distance_m)
    caster = RayCaster.for_mesh(mesh) if caster is None else caster
    k = Intrinsics.for_camera(camera, resolution_px)
    shape = (k.height_px, k.width_px)
    rays_cam = k.rays()
    rays = rays_cam @ t[:3, :3].T  # into the part frame
    hits = caster.cast(np.broadcast_to(t[:3, 3], rays.shape), rays)
    hit = hits.hit
    dist = np.where(hit, hits.distances_m, np.nan)
    depth = dist * rays_cam[:, 2]  # along the optical axis
    points = t[:3, 3] + dist[:, None] * rays
    cos_inc = np.full(len(rays), np.nan)
    cos_inc[hit] = -np.sum(mesh.face_normals[hits.face_ids[hit]] * rays[hit], axis=1)
    with np.errstate(invalid="ignore"):  # NaN compares False: misses are out of focus
        in_focus = (
            (np.abs(depth - focus) <= camera.dof_m / 2)
            & (cos_inc >= math.cos(max_incidence_rad))
            & hit
        )
    return Frame(
        pose=t,
        intrinsics=k,
        focus_distance_m=focus,
        dof_m=camera.dof_m,
        depth_m=depth.reshape(shape).astype(np.float32),
        face_ids=hits.face_ids.reshape(shape),
        points_m=points.reshape((*shape, 3)),
        cos_incidence=cos_inc.reshape(shape).astype(np.float32),
        in_focus=in_focus.reshape(shape),
    )


def render(
    mesh: InspectionMesh,
    camera: CameraModel,
    pose: ArrayLike,
    ring: LedRing,
    pattern: LedPattern,
    *,
    caster: RayCaster | None = None,
    resolution_px: int = DEFAULT_RESOLUTION_PX,
    focus_distance_m: float | None = None,
    max_incidence_rad: float = DEFAULT_MAX_INCIDENCE_RAD,
    reflectance: ArrayLike | float = 1.0,
    ambient: float = 0.05,
    full_scale_w_m2: float | None = None,
    defocus: bool = True,
) -> Render:
    """Render the grey image the camera at ``pose`` takes of ``mesh`` lit by ``pattern``.

    Parameters
    ----------
    mesh, camera, pose, caster, resolution_px, focus_distance_m, max_incidence_rad
        As for `image_geometry`.
    ring : LedRing
        The camera's LED ring (camera frame).
    pattern : LedPattern
        Level of each of its LEDs.
    reflectance : float or (m,) float in [0, 1]
        Lambertian reflectance, one for the part or one per face (markings, a checkerboard).
    ambient : float
        Ambient light as a share of full scale (before the reflectance).
    full_scale_w_m2 : float, W/m², optional
        Irradiance × reflectance that reads 255; by default 1.25 × `reference_irradiance`.
    defocus : bool
        Apply the depth-of-field blur.

    Returns
    -------
    Render

    Examples
    --------
    >>> from core.shapes import hollow_cylinder
    >>> from core.robot.lights import led_ring
    >>> from core.robot.cell import camera_pose
    >>> cam = CameraModel.preset("paper")
    >>> pose = camera_pose([0.3175, 0, 0.025], [-1, 0, 0], [0, 0, 1])
    >>> shot = render(hollow_cylinder(), cam, pose, led_ring(), LedPattern.uniform(384))
    >>> shot.image.shape, bool(shot.frame.in_focus[128, 128])
    ((256, 256), True)
    """
    frame = image_geometry(
        mesh,
        camera,
        pose,
        caster=caster,
        resolution_px=resolution_px,
        focus_distance_m=focus_distance_m,
        max_incidence_rad=max_incidence_rad,
    )
    rho = np.broadcast_to(np.asarray(reflectance, dtype=np.float64), (len(mesh.faces),))
    if np.any((rho < 0) | (rho > 1)):
        raise ValueError("reflectance must lie in [0, 1]")
    full = (
        _HEADROOM * reference_irradiance(ring, frame.focus_distance_m)
        if full_scale_w_m2 is None
        else full_scale_w_m2
    )
    hit = frame.hit
    radiance = _radiance(frame, mesh, ring, pattern, rho, full, ambient)
    coc = np.zeros(hit.shape)
    coc[hit] = (
        circle_of_confusion_m(camera, frame.depth_m[hit], frame.focus_distance_m)
        / frame.intrinsics.pixel_pitch_m
    )
    if defocus:
        radiance = _defocus(radiance, coc / (2 * math.sqrt(2)))
    image = np.clip(np.rint(radiance), 0, 255).astype(np.uint8)
    return Render(frame=frame, image=image, coc_px=coc.astype(np.float32), pattern=pattern)


def _radiance(
    frame: Frame,
    mesh: InspectionMesh,
    ring: LedRing,
    pattern: LedPattern,
    rho: NDArray[np.float64],
    full: float,
    ambient: float,
) -> NDArray[np.float64]:
    """Grey level before defocus and rounding, per pixel: 255 · ρ · (E/E_full + ambient) where
    the ray hits the part, 0 elsewhere; assumes validated input."""
    hit = frame.hit
    faces = frame.face_ids[hit]
    points_cam, normals_cam = to_camera(frame.pose, frame.points_m[hit], mesh.face_normals[faces])
    assert normals_cam is not None
    e = _shading_irradiance(ring, pattern, points_cam, normals_cam, frame.intrinsics)
    radiance = np.zeros(hit.shape)
    radiance[hit] = 255.0 * rho[faces] * (e / full + ambient)
    return radiance


def _shading_irradiance(
    ring: LedRing,
    pattern: LedPattern,
    points_cam: NDArray[np.float64],
    normals_cam: NDArray[np.float64],
    k: Intrinsics,
) -> NDArray[np.float64]:
    """Irradiance (W/m²) at the hit points: E = max(0, n · V(p)), V interpolated.

    V, the ring's vector irradiance, is smooth over the frustum, so it is evaluated exactly on a
    grid regular in (x/z, y/z, z) and interpolated trilinearly: cost grows with the grid and the
    lit LEDs, not with pixels × LEDs. Counting every lit LED as in front of the surface is exact
    unless the surface turns more than about 73° from the optical axis (beyond any incidence
    limit that counts as imaged), where LEDs behind its tangent plane subtract instead of adding
    nothing.
    """
    from scipy.interpolate import RegularGridInterpolator

    if len(points_cam) == 0:
        return np.zeros(0)
    z = points_cam[:, 2]
    su, sv = (k.cx_px + 0.5) / k.focal_px, (k.cy_px + 0.5) / k.focal_px
    tu = np.linspace(-su, su, _FIELD_NODES)
    tv = np.linspace(-sv, sv, _FIELD_NODES)
    z_lo, z_hi = float(z.min()), float(z.max())
    tz = np.linspace(z_lo, z_hi, max(2, math.ceil((z_hi - z_lo) / _FIELD_DEPTH_STEP_M) + 1))
    gu, gv, gz = np.meshgrid(tu, tv, tz, indexing="ij")
    nodes = np.column_stack([(gu * gz).ravel(), (gv * gz).ravel(), gz.ravel()])
    field = irradiance_vector(ring, pattern, nodes).reshape((*gu.shape, 3))
    query = np.column_stack([points_cam[:, 0] / z, points_cam[:, 1] / z, z])
    lo, hi = np.array([tu[0], tv[0], tz[0]]), np.array([tu[-1], tv[-1], tz[-1]])
    interpolate = RegularGridInterpolator((tu, tv, tz), field)
    vector = interpolate(np.clip(query, lo, hi))
    return np.maximum(np.sum(normals_cam * vector, axis=1), 0.0)


@functools.lru_cache(maxsize=8)
def _rays(k: Intrinsics) -> NDArray[np.float64]:
    """See `Intrinsics.rays`."""
    v, u = np.mgrid[0 : k.height_px, 0 : k.width_px]
    d = np.stack(
        [(u.ravel() - k.cx_px) / k.focal_px, (v.ravel() - k.cy_px) / k.focal_px, np.ones(u.size)],
        axis=1,
    )
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def _defocus(image: NDArray[np.float64], sigma_px: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per-pixel Gaussian blur of σ ``sigma_px``, blending the two nearest pre-blurred copies.

    Assumes validated input; σ beyond the largest level is clamped to it.
    """
    from scipy.ndimage import gaussian_filter

    top = float(sigma_px.max())
    # only the levels the image needs, plus the one above its largest σ
    count = int(np.searchsorted(_SIGMA_LEVELS_PX, top)) + 1
    levels = np.array(_SIGMA_LEVELS_PX[: min(count, len(_SIGMA_LEVELS_PX))])
    if len(levels) == 1:
        return image
    stack = np.stack([image, *(gaussian_filter(image, s, mode="nearest") for s in levels[1:])])
    # fractional level index per pixel, then a linear blend of its two neighbouring copies
    pos = np.interp(sigma_px, levels, np.arange(len(levels)))
    low = np.minimum(np.floor(pos).astype(np.int64), len(levels) - 2)
    frac = pos - low
    below = np.take_along_axis(stack, low[None], axis=0)[0]
    above = np.take_along_axis(stack, low[None] + 1, axis=0)[0]
    return (1 - frac) * below + frac * above


def _check_pose(pose: ArrayLike) -> NDArray[np.float64]:
    """A validated (4, 4) rigid transform."""
    t = np.asarray(pose, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"pose must be a (4, 4) transform, got shape {t.shape}")
    rot = t[:3, :3]
    rigid = np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0
    if not rigid or not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(
            "pose must be a rigid transform (orthonormal right-handed rotation, last row "
            "0 0 0 1): build it with viewpoint_pose or cell.camera_pose"
        )
    return t
