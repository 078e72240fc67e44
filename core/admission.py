"""Admission: the work a job asks for, estimated from the part's area before any task runs.

A dispatcher refuses a job whose estimate exceeds its limits at submit, with the estimate and
the limit in the message, instead of letting it hold a worker for minutes and dead-letter.
Every sample a plan draws is Poisson-disk or uniform at a fixed density, so its size is area ×
density; the views needed are at least the area over one view's footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.camera import CameraModel
from common.models import PlanSettings

__all__ = [
    "AdmissionLimits",
    "WorkEstimate",
    "estimate_work",
    "over_limit",
    "over_namespace_limit",
    "part_area_mm2",
]


@dataclass(frozen=True)
class AdmissionLimits:
    """The most work one job may ask for; the defaults admit parts up to about 2 m² of surface."""

    #: Points of the largest sample a job draws (planning or verification).
    max_sample_points: float = 2e7
    #: Views the part needs at least (its area over one view's footprint).
    max_viewpoints: float = 2e4
    #: Sample points of every running job of the namespace together, this one included: what
    #: one tenant may keep the cluster busy with.
    max_namespace_sample_points: float = 1e8

    def __post_init__(self) -> None:
        for name in ("max_sample_points", "max_viewpoints", "max_namespace_sample_points"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class WorkEstimate:
    """How much a job would compute: its part's area and the densities its settings imply."""

    area_mm2: float
    #: Density (points/mm²) of the planning sample, from the camera and the method.
    planning_per_mm2: float
    #: Density (points/mm²) of the verification sample (`PlanSettings.verify_points_per_mm2`).
    verify_per_mm2: float
    #: Area (mm²) one view images: the FOV circle, or the ROI's rectangle for a square footprint.
    footprint_mm2: float

    @property
    def sample_points(self) -> float:
        """Points of the largest sample the job draws."""
        return self.area_mm2 * max(self.planning_per_mm2, self.verify_per_mm2)

    @property
    def viewpoints(self) -> float:
        """The fewest views that can image the area (a lower bound, as the paper's K_min)."""
        return self.area_mm2 / self.footprint_mm2


def estimate_work(area_mm2: float, camera: CameraModel, settings: PlanSettings) -> WorkEstimate:
    """The work of planning a part of ``area_mm2`` with this camera and these settings."""
    from common.sampling import planning_density
    from core.pipeline.cover import cover_density

    if settings.method == "cover":
        planning_m2 = cover_density(camera, settings.footprint)
    else:
        planning_m2 = planning_density(camera, settings.points_per_fov)
    if settings.footprint == "square":
        width, height = camera.footprint_m
        footprint_m2 = width * height
    else:
        footprint_m2 = camera.fov_area_m2
    return WorkEstimate(
        area_mm2=area_mm2,
        planning_per_mm2=planning_m2 * 1e-6,
        verify_per_mm2=settings.verify_points_per_mm2,
        footprint_mm2=footprint_m2 * 1e6,
    )


def over_limit(estimate: WorkEstimate, limits: AdmissionLimits) -> str | None:
    """Why ``estimate`` exceeds ``limits``, in words a user can act on; None when admitted."""
    if estimate.sample_points > limits.max_sample_points:
        planning = estimate.planning_per_mm2 >= estimate.verify_per_mm2
        density = max(estimate.planning_per_mm2, estimate.verify_per_mm2)
        which = "planning" if planning else "verification"
        fix = "lower points_per_fov" if planning else "lower verify_points_per_mm2"
        return (
            f"the part needs about {_sci(estimate.sample_points)} {which} points (area "
            f"{_sci(estimate.area_mm2)} mm² × {_num(density)} points/mm²); this dispatcher "
            f"admits at most {_sci(limits.max_sample_points)} (--max-sample-points): check the "
            f"units, {fix}, or split the part"
        )
    if estimate.viewpoints > limits.max_viewpoints:
        return (
            f"the part needs at least {_sci(estimate.viewpoints)} viewpoints (area "
            f"{_sci(estimate.area_mm2)} mm² / {_num(estimate.footprint_mm2)} mm² per view); this "
            f"dispatcher admits at most {_sci(limits.max_viewpoints)} (--max-viewpoints): check "
            "the units, use a camera with a larger field of view, or split the part"
        )
    return None


def over_namespace_limit(
    estimate: WorkEstimate, running_points: float, limits: AdmissionLimits
) -> str | None:
    """Why a job of ``estimate`` would take its namespace over its limit, given the sample
    points of the namespace's running jobs; None when admitted."""
    total = running_points + estimate.sample_points
    if total <= limits.max_namespace_sample_points:
        return None
    return (
        f"the namespace's running jobs already hold about {_sci(running_points)} sample points "
        f"and this one needs {_sci(estimate.sample_points)}; together that exceeds the "
        f"{_sci(limits.max_namespace_sample_points)} this dispatcher admits per namespace "
        "(--max-namespace-sample-points): submit it again once some jobs end"
    )


def _sci(value: float) -> str:
    """A large count as a person reads it: ``6.0e6``, not ``6.0e+06``."""
    mantissa, _, exponent = f"{value:.1e}".partition("e")
    return f"{mantissa}e{int(exponent)}"


def _num(value: float) -> str:
    """A density or an area: three digits (``0.956``, ``105``), or `_sci` from 10⁴ on."""
    return f"{value:.3g}" if value < 1e4 else _sci(value)


def part_area_mm2(data: bytes, file_name: str, units: str) -> float:
    """Surface area (mm²) of a mesh file's triangles, read as the planners read it.

    Raises `MeshLoadError` when the bytes hold no readable triangles.
    """
    import tempfile
    from pathlib import Path

    import numpy as np

    from common.mesh_files import read_mesh_file
    from common.units import to_metres

    with tempfile.TemporaryDirectory(prefix="vantage-admit-") as folder:
        path = Path(folder) / Path(file_name).name
        path.write_bytes(data)
        vertices, faces, _ = read_mesh_file(path)
    # a triangle's area is half the norm of two edges' cross product
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * float(np.linalg.norm(cross, axis=1).sum())
    return area * (to_metres(units) * 1e3) ** 2
