"""A plan's verified coverage: its views checked on an independent uniform sample of the part.

The one place the check is assembled: the planner, a rebuilt plan's pictures and the robot
bridge use it.
"""

from __future__ import annotations

import math

import numpy as np

from common.camera import CameraModel
from common.coverage import CoverageReport, verify_coverage
from common.mesh import InspectionMesh
from common.models import Plan, PlanSettings
from common.raycast import RayCaster
from common.sampling import SurfaceSample, uniform_sample
from common.seeding import derive_seed
from core.stages import Seed

__all__ = ["verification_sample", "verification_seed", "verify_plan", "verify_views"]


def verify_views(
    mesh: InspectionMesh,
    caster: RayCaster,
    positions: np.ndarray,
    directions: np.ndarray,
    ups: np.ndarray,
    camera: CameraModel,
    settings: PlanSettings,
) -> CoverageReport:
    """The verified coverage of views planned with ``settings``: the plan's footprint and
    incidence limit on the independent verification sample."""
    return verify_coverage(
        mesh,
        positions,
        directions,
        camera,
        caster,
        max_incidence_rad=math.radians(settings.max_incidence_deg),
        density_per_m2=settings.verify_points_per_mm2 * 1e6,
        seed=verification_seed(settings),
        footprint=settings.footprint,
        ups=ups,
    )


def verify_plan(plan: Plan, mesh: InspectionMesh, caster: RayCaster) -> CoverageReport:
    """`verify_views` of a plan's viewpoints, with its camera and settings."""
    return verify_views(
        mesh,
        caster,
        np.array([v.position for v in plan.viewpoints]).reshape(-1, 3),
        np.array([v.direction for v in plan.viewpoints]).reshape(-1, 3),
        np.array([v.up for v in plan.viewpoints]).reshape(-1, 3),
        plan.camera,
        plan.settings,
    )


def verification_seed(settings: PlanSettings) -> int:
    """Seed of the independent sample a plan's coverage is verified on."""
    return derive_seed(settings.seed, Seed.VERIFY)


def verification_sample(mesh: InspectionMesh, settings: PlanSettings) -> SurfaceSample:
    """The independent sample a plan's coverage is verified on (the executed run's, too)."""
    return uniform_sample(
        mesh, settings.verify_points_per_mm2 * 1e6, seed=verification_seed(settings)
    )
