"""What a camera at a viewpoint images in focus: the FOV cone, DOF band and incidence limit.

One predicate serves segmentation (does a segment fit its view?), occlusion search and verified
coverage, so the planner's promise and the check of that promise are the same geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.types import Bools, Footprint, Points, Vectors

__all__ = ["ViewMasks", "paired_view_masks", "view_masks"]


@dataclass(frozen=True)
class ViewMasks:
    """Per (viewpoint, point) masks; each array is (v, n) or broadcast to it."""

    in_fov: Bools
    in_dof: Bools
    facing: Bools

    @property
    def imaged(self) -> Bools:
        """Points in the FOV, in focus and within the incidence limit (occlusion not checked)."""
        return self.in_fov & self.in_dof & self.facing


def view_masks(
    positions: Points,
    directions: Vectors,
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    fov_margin_m: float = 0.0,
    dof_margin_m: float = 0.0,
    footprint: Footprint = "circle",
    ups: Vectors | None = None,
) -> ViewMasks:
    """Return which points each viewpoint images, occlusion aside.

    Parameters
    ----------
    positions : (v, 3) float, metres
        Camera centres.
    directions : (v, 3) float, unit
        Optical axes, from the camera toward the part.
    points, normals : (n, 3) float, metres and unit
        Surface points and their outward normals.
    camera : CameraModel
        Gives the FOV circle at the focal plane (scaled along the perspective cone) and the DOF
        band centred on the focal plane at ``standoff_m``.
    max_incidence_rad : float, radians
        Largest angle between a point's normal and its ray to the camera.
    fov_margin_m, dof_margin_m : float, metres
        Shrink the FOV radius (or the square's half-sides) and the DOF half-band, for planning
        with a margin.
    footprint : {"circle", "square"}
        ``"circle"``: the paper's FOV circle, the inscribed circle of the ROI. ``"square"``: the
        ROI rectangle itself (``camera.footprint_m``), its height along ``ups``.
    ups : (v, 3) float, unit, optional
        Image-up vector of each viewpoint, orthogonal to its direction; needed for the square.

    Returns
    -------
    ViewMasks
        ``(v, n)`` masks.
    """
    rel = points[None, :, :] - positions[:, None, :]
    return _masks(
        rel,
        directions[:, None, :],
        normals[None, :, :],
        camera,
        max_incidence_rad,
        fov_margin_m,
        dof_margin_m,
        footprint,
        None if ups is None else ups[:, None, :],
    )


def paired_view_masks(
    positions: Points,
    directions: Vectors,
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    *,
    max_incidence_rad: float,
    fov_margin_m: float = 0.0,
    dof_margin_m: float = 0.0,
    footprint: Footprint = "circle",
    ups: Vectors | None = None,
) -> ViewMasks:
    """Like `view_masks`, but point ``i`` is tested only against viewpoint ``i``: (n,) masks."""
    return _masks(
        points - positions,
        directions,
        normals,
        camera,
        max_incidence_rad,
        fov_margin_m,
        dof_margin_m,
        footprint,
        ups,
    )


def _masks(
    rel: np.ndarray,
    axis: np.ndarray,
    normals: np.ndarray,
    camera: CameraModel,
    max_incidence_rad: float,
    fov_margin_m: float,
    dof_margin_m: float,
    footprint: Footprint = "circle",
    ups: np.ndarray | None = None,
) -> ViewMasks:
    """Masks from camera-to-point vectors ``rel``; assumes broadcastable, validated input."""
    depth = np.sum(rel * axis, axis=-1)  # along the optical axis
    dist_sq = np.sum(rel * rel, axis=-1)
    standoff = camera.standoff_m
    if footprint == "circle":
        radial_sq = dist_sq - depth**2  # squared distance from the optical axis
        # the FOV circle is given at the focal plane; a pinhole scales it with depth
        radius = np.maximum((camera.fov_radius_m - fov_margin_m) * depth / standoff, 0.0)
        in_fov = (depth > 0) & (radial_sq <= radius**2)
    else:
        in_fov = _in_rectangle(rel, axis, depth, camera, fov_margin_m, ups)
    in_dof = np.abs(depth - standoff) <= camera.dof_m / 2 - dof_margin_m
    # incidence: the angle between the normal and the ray back to the camera
    cos_inc = -np.sum(rel * normals, axis=-1) / np.sqrt(np.maximum(dist_sq, 1e-24))
    facing = cos_inc >= np.cos(max_incidence_rad)
    return ViewMasks(in_fov=in_fov, in_dof=in_dof, facing=facing)


def _in_rectangle(
    rel: np.ndarray,
    axis: np.ndarray,
    depth: np.ndarray,
    camera: CameraModel,
    fov_margin_m: float,
    ups: np.ndarray | None,
) -> np.ndarray:
    """Whether each point falls in the ROI rectangle (width along right, height along up)."""
    if ups is None:
        raise ValueError("footprint 'square' needs ups: pass each viewpoint's image-up vector")
    width, height = camera.footprint_m
    scale = depth / camera.standoff_m  # the rectangle is given at the focal plane
    right = np.cross(axis, ups)  # image x: right-handed with the axis and up
    x = np.sum(rel * right, axis=-1)
    y = np.sum(rel * ups, axis=-1)
    half_w = np.maximum((width / 2 - fov_margin_m) * scale, 0.0)
    half_h = np.maximum((height / 2 - fov_margin_m) * scale, 0.0)
    return (depth > 0) & (np.abs(x) <= half_w) & (np.abs(y) <= half_h)
