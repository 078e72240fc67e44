"""The paper method's stages: sample → planar patches → FOV segments and their viewpoints.

Each stage is a pure function of its inputs and a seed derived from the job seed; the fov and
viewpoints stages run once per planar patch (together, one shard each on the cluster).
"""

from __future__ import annotations

import math

import numpy as np

from common.camera import CameraModel
from common.mesh import InspectionMesh
from common.models import PlanSettings
from common.raycast import RayCaster
from common.sampling import SurfaceSample, planning_density, poisson_disk_sample, sample_spacing
from common.seeding import derive_seed
from core.segmentation.fov import FovSettings, PatchSegmentation, segment_patch
from core.segmentation.grow import grow_regions
from core.segmentation.planar import PlanarSegmentation, segment_planar, segment_planar_regions
from core.stages import Seed
from core.viewpoints.occlusion import OcclusionSettings, PlacedView, place_views

__all__ = ["fov_stage", "planar_stage", "sample_stage", "views_stage"]


def sample_stage(
    mesh: InspectionMesh, camera: CameraModel, settings: PlanSettings
) -> SurfaceSample:
    """Stage "sample": the Poisson-disk planning sample of the part."""
    density = planning_density(camera, settings.points_per_fov)
    return poisson_disk_sample(mesh, density, seed=derive_seed(settings.seed, Seed.SAMPLE))


def planar_stage(
    sample: SurfaceSample, camera: CameraModel, settings: PlanSettings
) -> PlanarSegmentation:
    """Stage "planar": planar patches that fit the depth of field.

    With ``settings.presegment == "region_growing"`` the sample is first grown into smooth
    faces (neighbours within 4 sample spacings, about two point pitches) and the search runs
    within each face.
    """
    density = planning_density(camera, settings.points_per_fov)
    neighbour_m = 4 * sample_spacing(density)
    max_inc = math.radians(settings.max_incidence_deg)
    seed = derive_seed(settings.seed, Seed.PLANAR)
    if settings.presegment == "region_growing":
        grown = grow_regions(sample.points, sample.normals, radius_m=neighbour_m)
        return segment_planar_regions(
            sample.points,
            sample.normals,
            grown.labels,
            camera,
            max_incidence_rad=max_inc,
            neighbour_m=neighbour_m,
            seed=seed,
            restarts=settings.planar_restarts,
        )
    return segment_planar(
        sample.points,
        sample.normals,
        camera,
        max_incidence_rad=max_inc,
        neighbour_m=neighbour_m,
        seed=seed,
        restarts=settings.planar_restarts,
    )


def fov_stage(
    sample: SurfaceSample,
    planar: PlanarSegmentation,
    patch: int,
    camera: CameraModel,
    settings: PlanSettings,
) -> PatchSegmentation:
    """Stage "fov", one shard: the FOV segments of planar patch ``patch``.

    Its seed depends only on the job seed and the patch index, so any worker gives the same
    answer for the same shard.
    """
    density = planning_density(camera, settings.points_per_fov)
    fov_settings = FovSettings(
        density_per_m2=density,
        max_incidence_rad=math.radians(settings.max_incidence_deg),
        fov_margin_m=settings.fov_margin_spacings * sample_spacing(density),
        search=settings.search,
    )
    members = np.flatnonzero(planar.labels == patch)
    return segment_patch(
        sample.points[members],
        sample.normals[members],
        camera,
        fov_settings,
        seed=derive_seed(settings.seed, Seed.FOV, patch),
    )


def views_stage(
    caster: RayCaster,
    sample: SurfaceSample,
    planar: PlanarSegmentation,
    patch: int,
    segmentation: PatchSegmentation,
    camera: CameraModel,
    settings: PlanSettings,
) -> list[PlacedView]:
    """Stage "viewpoints", one shard: clear viewpoints for the segments of planar patch
    ``patch`` (occlusion search, halving segments that have none). Runs with its fov shard."""
    members = np.flatnonzero(planar.labels == patch)
    segments = [members[segmentation.labels == label] for label in range(segmentation.k)]
    return place_views(
        sample.points,
        sample.normals,
        segments,
        camera,
        caster,
        OcclusionSettings(
            max_incidence_rad=math.radians(settings.max_incidence_deg),
            theta_max_rad=math.radians(settings.theta_max_deg),
        ),
        seed=derive_seed(settings.seed, Seed.OCCLUSION, patch),
    )
