"""The last stage of either method: regions and visiting order, the verified coverage, and the
plan file with its metrics, built once for both (`_plan`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.coverage import CoverageReport
from common.imaging import paired_view_masks
from common.mesh import InspectionMesh
from common.models import (
    PLAN_SCHEMA,
    PartInfo,
    PatchReport,
    Plan,
    PlanMetrics,
    PlanSettings,
    Viewpoint,
)
from common.placement import up_vectors
from common.raycast import RayCaster
from common.sampling import SurfaceSample, planning_density
from common.seeding import derive_seed
from core.pipeline.verify import verify_views
from core.segmentation.fov import PatchSegmentation
from core.segmentation.planar import PlanarSegmentation
from core.stages import Seed
from core.viewpoints.coverage_plan import CoverPlan, blind_mask
from core.viewpoints.occlusion import PlacedView
from core.viewpoints.regions import Regions, assign_regions, traversal_order

__all__ = ["Finished", "Timer", "finish_cover", "finish_stage"]

#: A timer of named steps: ``with timer("regions"): ...`` (``timer(name, steps)``).
Timer = Callable[..., AbstractContextManager[None]]


@dataclass
class Finished:
    """What the last stage produces: the plan and the arrays behind its pictures."""

    plan: Plan
    view_of_point: np.ndarray  # (n,), viewpoint id per sample point
    coverage: CoverageReport


@dataclass(frozen=True)
class _Views:
    """The plan's views, one row each: poses and what the plan file says of each."""

    positions: np.ndarray  # (k, 3), metres
    directions: np.ndarray  # (k, 3), unit
    ups: np.ndarray  # (k, 3), unit
    tilt_rad: np.ndarray  # (k,)
    points: np.ndarray  # (k,), planning points each view is responsible for
    planar_patch: np.ndarray  # (k,)
    hidden_points: np.ndarray  # (k,)


@dataclass(frozen=True)
class _Verified:
    """The views' regions and visiting order, and their verified coverage."""

    regions: Regions
    order: np.ndarray  # (k,), position of each view in the visiting sequence
    coverage: CoverageReport


@dataclass(frozen=True)
class _Quality:
    """Eqs. 4 and 5 of the plan: the constraint violation (share of planning points their own
    view does not image: FOV, depth of field, incidence, line of sight) and the packing
    efficiency (points a view images over the points its footprint holds).

    The paper method (`_segment_quality`) averages both over its segments, as the paper does:
    each segment is one view's, non-empty by construction, with the paper's circular FOV and no
    roll, at the nominal planning density; a strict plan's violation is 0. The cover method
    (`_point_quality`) chooses views to cover points, not segments: each point goes to the
    nearest view imaging it, or to the nearest view at all when none does (a blind spot), so a
    view may own few points or none and a per-view share would be undefined; its violation is
    pooled over the points instead, each view judged with the plan's footprint and roll, at the
    sample's measured density.
    """

    violation: float
    packing: float


@dataclass(frozen=True)
class _Report:
    """The metrics only one method measures: the paper's segmentation, the cover's candidates
    and blind area; each holds its "not measured" value for the other method."""

    planar_patches: int = 0
    planar_iterations: int = 0
    planar_tried_k: tuple[int, ...] = ()
    fov_iterations: int = 0
    patches: tuple[PatchReport, ...] = ()
    occluded_viewpoints: tuple[int, ...] = ()
    occlusion_splits: int = 0
    candidates: int | None = None
    blind_mm2: float | None = None
    unplanned_mm2: float | None = None


def _untimed(name: str, steps: int = 1) -> AbstractContextManager[None]:
    """A timer that measures nothing."""
    return nullcontext()


def finish_stage(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    planar: PlanarSegmentation,
    patches: list[PatchSegmentation],
    views: list[list[PlacedView]],
    camera: CameraModel,
    settings: PlanSettings,
    *,
    software: str,
    timer: Timer = _untimed,
) -> Finished:
    """Stages "regions" and "coverage", joined over every patch's viewpoints: the plan."""
    placed = [view for patch_views in views for view in patch_views]
    directions = np.array([p.direction for p in placed])
    final = _Views(
        positions=np.array([p.position for p in placed]),
        directions=directions,
        ups=up_vectors(directions),
        tilt_rad=np.array([p.theta_rad for p in placed], dtype=np.float64),
        points=np.array([len(p.members) for p in placed], dtype=np.int64),
        planar_patch=np.array([int(planar.labels[p.members[0]]) for p in placed], dtype=np.int64),
        hidden_points=np.array([p.hidden for p in placed], dtype=np.int64),
    )
    verified = _order_and_verify(mesh, caster, final, camera, settings, timer)
    view_of_point = np.empty(len(sample), dtype=np.int64)
    for i, view in enumerate(placed):
        view_of_point[view.members] = i
    report = _Report(
        planar_patches=planar.k,
        planar_iterations=planar.iterations,
        planar_tried_k=planar.tried,
        fov_iterations=sum(p.iterations for p in patches),
        patches=tuple(
            PatchReport(
                patch=i,
                points=int((planar.labels == i).sum()),
                method=p.method,
                iterations=p.iterations,
                tried_k=p.tried,
                segments=p.k,
                search_cv=round(p.search_cv, 6),
                splits=p.splits,
            )
            for i, p in enumerate(patches)
        ),
        occluded_viewpoints=tuple(i for i, v in enumerate(placed) if v.hidden),
        occlusion_splits=len(placed) - sum(p.k for p in patches),
    )
    quality = _segment_quality(sample, final, view_of_point, camera, caster, settings)
    plan = _plan(mesh, len(sample), final, verified, quality, report, camera, settings, software)
    return Finished(plan, view_of_point, verified.coverage)


def finish_cover(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    cover: CoverPlan,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    software: str,
    timer: Timer = _untimed,
) -> Finished:
    """Stages "regions" and "coverage" of the cover method: the plan, with blind spots.

    The same regions, visiting order and verification as `finish_stage`, with the plan's
    footprint and rolls. Uncovered verification points are then split into *blind* ones, which
    no camera at the stand-off can image (`blind_mask`), and the rest, which the plan left out.
    """
    k = len(cover.positions)
    final = _Views(
        positions=cover.positions,
        directions=cover.directions,
        ups=cover.ups,
        tilt_rad=cover.tilt_rad,
        points=np.bincount(cover.view_of_point, minlength=k),
        planar_patch=np.zeros(k, dtype=np.int64),
        hidden_points=np.zeros(k, dtype=np.int64),
    )
    verified = _order_and_verify(mesh, caster, final, camera, settings, timer)
    with timer("coverage"):
        blind_mm2 = _blind_mm2(mesh, caster, verified.coverage, camera, settings)
    uncovered_mm2 = round(verified.coverage.uncovered_m2 * 1e6, 3)
    report = _Report(
        candidates=cover.candidates,
        blind_mm2=blind_mm2,
        unplanned_mm2=round(max(uncovered_mm2 - blind_mm2, 0.0), 3),
    )
    quality = _point_quality(mesh, sample, final, cover.view_of_point, camera, caster, settings)
    plan = _plan(mesh, len(sample), final, verified, quality, report, camera, settings, software)
    return Finished(plan, cover.view_of_point, verified.coverage)


def _order_and_verify(
    mesh: InspectionMesh,
    caster: RayCaster,
    views: _Views,
    camera: CameraModel,
    settings: PlanSettings,
    timer: Timer,
) -> _Verified:
    """Stages "regions" (regions and visiting order) and "coverage" (the verified coverage,
    with the plan's footprint), shared by both planning methods."""
    positions, directions = views.positions, views.directions
    with timer("regions"):
        regions = assign_regions(
            positions, directions, k=settings.regions, seed=derive_seed(settings.seed, Seed.REGIONS)
        )
        order = traversal_order(positions, directions, regions, band_m=camera.fov_radius_m)
    with timer("coverage"):
        coverage = verify_views(mesh, caster, positions, directions, views.ups, camera, settings)
    return _Verified(regions, order, coverage)


def _blind_mm2(
    mesh: InspectionMesh,
    caster: RayCaster,
    coverage: CoverageReport,
    camera: CameraModel,
    settings: PlanSettings,
) -> float:
    """Area (mm², verification sample) of the uncovered points no camera can image at all."""
    missed = coverage.points[np.flatnonzero(~coverage.covered)]
    faces = caster.closest_faces(missed) if len(missed) else np.zeros(0, dtype=np.int64)
    blind = blind_mask(
        missed,
        mesh.face_normals[faces],
        camera,
        caster,
        max_incidence_rad=math.radians(settings.max_incidence_deg),
    )
    per_point_mm2 = coverage.area_m2 * 1e6 / max(coverage.samples, 1)
    return round(float(blind.sum()) * per_point_mm2, 3)


def _segment_quality(
    sample: SurfaceSample,
    views: _Views,
    view_of_point: np.ndarray,
    camera: CameraModel,
    caster: RayCaster,
    settings: PlanSettings,
) -> _Quality:
    """`_Quality` of the paper method: eqs. 4 and 5 averaged over the final segments, each
    against the viewpoint actually chosen."""
    positions, directions = views.positions[view_of_point], views.directions[view_of_point]
    imaged = paired_view_masks(
        positions,
        directions,
        sample.points,
        sample.normals,
        camera,
        max_incidence_rad=math.radians(settings.max_incidence_deg),
    ).imaged
    imaged &= caster.line_of_sight(positions, sample.points)
    k = len(views.positions)
    counts = np.bincount(view_of_point, minlength=k)
    inside = np.bincount(view_of_point, weights=imaged, minlength=k)
    density = planning_density(camera, settings.points_per_fov)
    violation = float(np.mean((counts - inside) / counts))
    return _Quality(violation, float(np.mean(inside / (density * camera.fov_area_m2))))


def _point_quality(
    mesh: InspectionMesh,
    sample: SurfaceSample,
    views: _Views,
    view_of_point: np.ndarray,
    camera: CameraModel,
    caster: RayCaster,
    settings: PlanSettings,
) -> _Quality:
    """`_Quality` of the cover method: the violation pooled over the planning points, each
    against its responsible view with the plan's footprint and roll."""
    positions = views.positions[view_of_point]
    imaged = paired_view_masks(
        positions,
        views.directions[view_of_point],
        sample.points,
        sample.normals,
        camera,
        max_incidence_rad=math.radians(settings.max_incidence_deg),
        footprint=settings.footprint,
        ups=views.ups[view_of_point],
    ).imaged
    imaged &= caster.line_of_sight(positions, sample.points)
    k = len(views.positions)
    counts = np.bincount(view_of_point, minlength=k)
    inside = np.bincount(view_of_point, weights=imaged, minlength=k)
    width, height = camera.footprint_m
    area = camera.fov_area_m2 if settings.footprint == "circle" else width * height
    density = len(sample.points) / mesh.area_m2
    violation = float(np.sum(counts - inside) / max(len(sample.points), 1))
    return _Quality(violation, float(np.mean(inside / (density * area))) if k else 0.0)


def _plan(
    mesh: InspectionMesh,
    sample_points: int,
    views: _Views,
    verified: _Verified,
    quality: _Quality,
    report: _Report,
    camera: CameraModel,
    settings: PlanSettings,
    software: str,
) -> Plan:
    """The plan file of either method: its viewpoints in order, and its metrics."""
    viewpoints = tuple(
        Viewpoint(
            id=i,
            position=_vec(views.positions[i]),
            direction=_vec(views.directions[i]),
            up=_vec(views.ups[i]),
            focus_distance=camera.standoff_m,
            region=verified.regions.name_of(i),
            order=int(verified.order[i]),
            planar_patch=int(views.planar_patch[i]),
            points=int(views.points[i]),
            hidden_points=int(views.hidden_points[i]),
            tilt_deg=round(math.degrees(float(views.tilt_rad[i])), 6),
        )
        for i in range(len(views.positions))
    )
    coverage = verified.coverage
    metrics = PlanMetrics(
        viewpoints=len(viewpoints),
        planar_patches=report.planar_patches,
        sample_points=sample_points,
        coverage=round(coverage.coverage, 6),
        uncovered_mm2=round(coverage.uncovered_m2 * 1e6, 3),
        constraint_violation=round(quality.violation, 6),
        packing_efficiency=round(quality.packing, 6),
        planar_iterations=report.planar_iterations,
        planar_tried_k=report.planar_tried_k,
        fov_iterations=report.fov_iterations,
        patches=report.patches,
        occluded_viewpoints=report.occluded_viewpoints,
        occlusion_splits=report.occlusion_splits,
        candidates=report.candidates,
        blind_mm2=report.blind_mm2,
        unplanned_mm2=report.unplanned_mm2,
    )
    return Plan(
        schema=PLAN_SCHEMA,
        software=software,
        part=_part_info(mesh),
        camera=camera,
        settings=settings,
        viewpoints=viewpoints,
        metrics=metrics,
    )


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    """A 3-vector as plain floats rounded to 1e-12 (sub-picometre), -0.0 made 0.0, for a stable
    file."""
    x, y, z = (round(float(c), 12) + 0.0 for c in v)
    return (x, y, z)


def _part_info(mesh: InspectionMesh) -> PartInfo:
    """The part's identity and size for the plan file."""
    return PartInfo(
        name=mesh.name,
        file=mesh.name,
        sha256=mesh.source_sha256,
        units=mesh.units,
        faces=len(mesh.faces),
        area_mm2=round(mesh.area_m2 * 1e6, 6),
        repairs=mesh.report.fixes,
        warnings=mesh.report.warnings,
    )
