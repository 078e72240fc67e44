"""The cover method's stages: its planning sample, then coverage-driven selection from candidate
viewpoints (`core.viewpoints.coverage_plan`), one shard per region, joined by a merge."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.mesh import InspectionMesh
from common.models import PlanSettings
from common.raycast import RayCaster
from common.sampling import SurfaceSample, poisson_disk_sample, uniform_sample
from common.seeding import derive_seed
from common.types import Footprint
from core.stages import Seed
from core.viewpoints.coverage_plan import (
    CoverPlan,
    CoverSettings,
    RegionCover,
    StepCallback,
    merge_regions,
    plan_region,
    region_labels,
)

__all__ = [
    "COVER_POINTS_PER_FOOTPRINT",
    "CoverSplit",
    "cover_check_sample",
    "cover_density",
    "cover_merge_stage",
    "cover_region_count",
    "cover_sample_stage",
    "cover_settings",
    "cover_shard_stage",
    "cover_split",
    "cover_stage",
]

#: Planning points of the cover method per view footprint (the circle's or the square's area):
#: dense enough that covering them with the planning margins (`CoverSettings`) leaves little
#: between the points uncovered. What is left there scales with the point spacing over the
#: footprint's size, so a fixed count per footprint keeps it the same for any camera; the
#: paper camera's circle gets 3.1 points per mm², its larger square 2.4.
COVER_POINTS_PER_FOOTPRINT = 320.0


def cover_density(camera: CameraModel, footprint: Footprint) -> float:
    """Planning sample density (points per m²) of the cover method: `COVER_POINTS_PER_FOOTPRINT`
    in one footprint."""
    if footprint == "circle":
        area = camera.fov_area_m2
    else:
        width, height = camera.footprint_m
        area = width * height
    return COVER_POINTS_PER_FOOTPRINT / area


def cover_sample_stage(
    mesh: InspectionMesh, camera: CameraModel, settings: PlanSettings
) -> SurfaceSample:
    """Stage "sample" of the cover method: a Poisson-disk sample at `cover_density`."""
    return poisson_disk_sample(
        mesh,
        cover_density(camera, settings.footprint),
        seed=derive_seed(settings.seed, Seed.COVER_SAMPLE),
    )


def cover_settings(settings: PlanSettings) -> CoverSettings:
    """The cover method's knobs for these plan settings."""
    return CoverSettings(
        max_incidence_rad=math.radians(settings.max_incidence_deg),
        footprint=settings.footprint,
        ilp_seconds=settings.ilp_seconds,
        region_area_m2=settings.cover_region_mm2 * 1e-6,
    )


def cover_region_count(mesh: InspectionMesh, settings: PlanSettings) -> int:
    """Region shards of the cover method for this part: about one per `region_area_m2`."""
    return max(1, round(mesh.area_m2 / cover_settings(settings).region_area_m2))


def cover_check_sample(mesh: InspectionMesh, settings: PlanSettings) -> SurfaceSample:
    """The cover method's repair sample: uniform at the verification density, seeded apart
    from the verifier's, so the verified coverage stays an independent measurement."""
    return uniform_sample(
        mesh, settings.verify_points_per_mm2 * 1e6, seed=derive_seed(settings.seed, Seed.CHECK)
    )


@dataclass(frozen=True)
class CoverSplit:
    """The cover method's check sample and the region of every planning and check point: the
    same on every worker, so a process running several shards computes it once."""

    check: SurfaceSample
    labels: np.ndarray  # (n,) region of each planning point
    check_labels: np.ndarray  # (m,) region of each check point


def cover_split(mesh: InspectionMesh, sample: SurfaceSample, settings: PlanSettings) -> CoverSplit:
    """The check sample and the regions (`region_labels`) of this part and sample."""
    check = cover_check_sample(mesh, settings)
    labels, check_labels = region_labels(
        sample.points,
        check.points,
        cover_region_count(mesh, settings),
        seed=derive_seed(settings.seed, Seed.ANCHORS),
    )
    return CoverSplit(check, labels, check_labels)


def cover_shard_stage(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    region: int,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    split: CoverSplit | None = None,
    on_step: StepCallback | None = None,
) -> RegionCover:
    """Stage "cover", one shard: the views of region ``region`` (candidates, coverage matrix,
    set cover and repair; `core.viewpoints.coverage_plan.plan_region`, which tells
    ``on_step`` of each step). ``split``, when given, is `cover_split` of the same inputs."""
    if split is None:
        split = cover_split(mesh, sample, settings)
    mine = split.check_labels == region
    return plan_region(
        sample.points,
        sample.normals,
        split.labels,
        region,
        split.check.points[mine],
        split.check.normals[mine],
        camera,
        caster,
        cover_settings(settings),
        seed=derive_seed(settings.seed, Seed.ANCHORS),
        on_step=on_step,
    )


def cover_merge_stage(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    covers: list[RegionCover],
    camera: CameraModel,
    settings: PlanSettings,
    *,
    check: SurfaceSample | None = None,
) -> CoverPlan:
    """The regions' views joined, the doubles along their boundaries pruned. ``check``, when
    given, is `cover_check_sample` of the same inputs."""
    if check is None:
        check = cover_check_sample(mesh, settings)
    return merge_regions(
        sample.points,
        sample.normals,
        check.points,
        check.normals,
        covers,
        camera,
        caster,
        cover_settings(settings),
    )


def _step_reporter(
    report: Callable[[str, int, int], None], region: int, count: int
) -> StepCallback:
    """The step callback of region ``region`` of ``count``, as pipeline progress."""
    return lambda step: report(f"cover/{step}", region, count)


def cover_stage(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    progress: Callable[[str, int, int], None] | None = None,
) -> CoverPlan:
    """Stage "cover" in process: every region shard in turn (their compiled kernels use every
    core), then the merge; the cluster runs the same shards as tasks on many workers.

    ``progress`` (the pipeline's callback) hears ``("cover", regions done, regions)`` as each
    region finishes, and ``("cover/<step>", regions done, regions)`` as each step of a region
    (`REGION_STEPS`) starts, then ``"cover/merge"``.
    """
    report = progress or (lambda stage, done, total: None)
    split = cover_split(mesh, sample, settings)
    count = cover_region_count(mesh, settings)
    covers: list[RegionCover] = []
    for region in range(count):
        on_step = _step_reporter(report, region, count)
        covers.append(
            cover_shard_stage(
                mesh, caster, sample, region, camera, settings, split=split, on_step=on_step
            )
        )
        report("cover", region + 1, count)
    report("cover/merge", count, count)
    return cover_merge_stage(mesh, caster, sample, covers, camera, settings, check=split.check)
