"""Verified coverage: which share of a part's area a set of viewpoints actually images in focus.

Independent of how the plan was made: a fresh uniform sample of the surface (default 10 points
per mm²), each point counted covered when some viewpoint has it inside the FOV cone, inside the
DOF band, at incidence within the limit, and in line of sight (ray cast against the part).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.camera import CameraModel
from common.imaging import paired_view_masks
from common.sampling import uniform_sample
from common.types import Bools, Footprint, Points, Vectors

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from common.raycast import RayCaster

__all__ = [
    "VERIFY_DENSITY_PER_M2",
    "CoverageReport",
    "footprint_radius_m",
    "imaged_pairs",
    "verify_coverage",
]

#: Default density of the verification sample: 10 points per mm².
VERIFY_DENSITY_PER_M2 = 10e6


@dataclass(frozen=True)
class CoverageReport:
    """The verified share of the area imaged, and where it falls short."""

    coverage: float  # 0–1, share of the area covered
    area_m2: float
    samples: int
    covered: Bools  # (samples,), per verification point
    points: Points  # (samples, 3), the verification points, metres

    @property
    def uncovered_m2(self) -> float:
        """Area (m²) no viewpoint images."""
        return (1.0 - self.coverage) * self.area_m2


def footprint_radius_m(camera: CameraModel, footprint: Footprint) -> float:
    """Radius (m) of the smallest circle holding the footprint at the focal plane."""
    if footprint == "circle":
        return camera.fov_radius_m
    width, height = camera.footprint_m
    return math.hypot(width, height) / 2


def imaged_pairs(
    positions: Points,
    directions: Vectors,
    points: Points,
    normals: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    *,
    max_incidence_rad: float,
    footprint: Footprint = "circle",
    ups: Vectors | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Every (viewpoint, point) pair where the viewpoint images the point, occlusion included.

    Only points inside a sphere around each viewpoint's focal-plane centre are tested (a k-d
    tree query), so memory grows with the pairs that can interact, not with views × points.
    With ``footprint="square"`` the ROI rectangle, rolled by ``ups`` (v, 3), replaces the FOV
    circle (see `common.imaging.view_masks`).

    Returns
    -------
    view_ids, point_ids : (m,) int64
    """
    from scipy.spatial import cKDTree

    if len(positions) == 0 or len(points) == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    half_dof = camera.dof_m / 2
    reach = math.hypot(
        footprint_radius_m(camera, footprint) * (1 + half_dof / camera.standoff_m), half_dof
    )
    centres = positions + directions * camera.standoff_m
    near = cKDTree(points).query_ball_point(centres, r=reach * (1 + 1e-9))
    counts = np.fromiter((len(n) for n in near), dtype=np.int64, count=len(near))
    view_ids = np.repeat(np.arange(len(positions)), counts)
    point_ids = np.fromiter((i for n in near for i in n), dtype=np.int64, count=int(counts.sum()))
    masks = paired_view_masks(
        positions[view_ids],
        directions[view_ids],
        points[point_ids],
        normals[point_ids],
        camera,
        max_incidence_rad=max_incidence_rad,
        footprint=footprint,
        ups=None if ups is None else ups[view_ids],
    )
    keep = masks.imaged
    view_ids, point_ids = view_ids[keep], point_ids[keep]
    seen = caster.line_of_sight(positions[view_ids], points[point_ids])
    return view_ids[seen], point_ids[seen]


def verify_coverage(
    mesh: InspectionMesh,
    positions: Points,
    directions: Vectors,
    camera: CameraModel,
    caster: RayCaster,
    *,
    max_incidence_rad: float,
    density_per_m2: float = VERIFY_DENSITY_PER_M2,
    seed: int = 0,
    footprint: Footprint = "circle",
    ups: Vectors | None = None,
) -> CoverageReport:
    """Measure the share of ``mesh``'s area that the viewpoints image in focus and unoccluded.

    Parameters
    ----------
    mesh : InspectionMesh
    positions, directions : (v, 3) float, metres and unit
        Camera centres and optical axes (camera toward part).
    camera : CameraModel
    caster : RayCaster
        Built over ``mesh``.
    max_incidence_rad : float, radians
    density_per_m2 : float
        Density of the verification sample; at least 10 points/mm² is meaningful.
    seed : int
        Seeds the verification sample (not the planner's).
    footprint : {"circle", "square"}
        What each view images: the FOV circle, or the ROI rectangle rolled by ``ups``.
    ups : (v, 3) float, unit, optional
        Image-up vectors, needed for the square.
    """
    sample = uniform_sample(mesh, density_per_m2, seed=seed)
    _, point_ids = imaged_pairs(
        positions,
        directions,
        sample.points,
        sample.normals,
        camera,
        caster,
        max_incidence_rad=max_incidence_rad,
        footprint=footprint,
        ups=ups,
    )
    covered = np.zeros(len(sample), dtype=bool)
    covered[point_ids] = True
    return CoverageReport(
        coverage=float(covered.mean()),
        area_m2=mesh.area_m2,
        samples=len(sample),
        covered=covered,
        points=sample.points,
    )
