"""The planning pipeline, composed once: sample → planar patches → FOV segments → viewpoints →
occlusion → regions and order → verified coverage.

`vantage plan` runs it in process; the cluster's job DAG runs the same stage functions.
Each stage is a pure function of its inputs and a seed derived from the job seed.

With ``settings.method == "cover"`` the middle stages are replaced by one, `cover_stage`:
coverage-driven selection from candidate viewpoints (`core.viewpoints.coverage_plan`), one
shard per region (`cover_shard_stage`) joined by `cover_merge_stage`, then the same regions,
order and verified coverage (`finish_cover`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.coverage import CoverageReport, verify_coverage
from common.imaging import paired_view_masks
from common.mesh import InspectionMesh
from common.models import PartInfo, PatchReport, Plan, PlanMetrics, PlanSettings, Viewpoint
from common.raycast import RayCaster
from common.sampling import (
    SurfaceSample,
    planning_density,
    poisson_disk_sample,
    sample_spacing,
    uniform_sample,
)
from common.seeding import derive_seed
from common.types import Footprint
from core.segmentation.fov import FovSettings, PatchSegmentation, segment_patch
from core.segmentation.grow import grow_regions
from core.segmentation.planar import PlanarSegmentation, segment_planar, segment_planar_regions
from core.viewpoints.coverage_plan import (
    CoverPlan,
    CoverSettings,
    RegionCover,
    blind_mask,
    merge_regions,
    plan_region,
    region_labels,
)
from core.viewpoints.occlusion import OcclusionSettings, PlacedView, place_views
from core.viewpoints.placement import up_vectors
from core.viewpoints.regions import Regions, assign_regions, traversal_order

__all__ = [
    "COVER_STAGES",
    "STAGES",
    "CoverSplit",
    "Finished",
    "PlanRun",
    "cover_check_sample",
    "cover_density",
    "cover_merge_stage",
    "cover_region_count",
    "cover_sample_stage",
    "cover_shard_stage",
    "cover_split",
    "cover_stage",
    "finish_cover",
    "finish_stage",
    "fov_stage",
    "plan_part",
    "planar_stage",
    "sample_stage",
    "verification_sample",
    "verification_seed",
    "verify_plan",
    "verify_views",
    "views_stage",
]

#: Stage names, in order, as reported in timings and progress.
STAGES = ("sample", "planar", "fov", "viewpoints", "regions", "coverage")

#: Stage names of the cover method, in order.
COVER_STAGES = ("sample", "cover", "regions", "coverage")

#: Seed streams, so each stage's randomness is independent of the others'.
_SAMPLE, _PLANAR, _FOV, _OCCLUSION, _REGIONS, _VERIFY = range(6)
#: Seed streams of the cover method: its planning sample, anchors and repair check sample.
_COVER_SAMPLE, _ANCHORS, _CHECK = 6, 7, 8

#: Planning points of the cover method per view footprint (the circle's or the square's area):
#: dense enough that covering them with the planning margins (`CoverSettings`) leaves little
#: between the points uncovered. What is left there scales with the point spacing over the
#: footprint's size, so a fixed count per footprint keeps it the same for any camera; the
#: paper camera's circle gets 3.1 points per mm², its larger square 2.4.
COVER_POINTS_PER_FOOTPRINT = 320.0

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass
class PlanRun:
    """A plan with what produced it: timings (s) and the arrays behind the pictures."""

    plan: Plan
    timings: dict[str, float]
    sample: SurfaceSample
    patch_labels: np.ndarray  # (n,), planar patch per sample point
    view_of_point: np.ndarray  # (n,), viewpoint id per sample point
    coverage: CoverageReport

    @property
    def planning_seconds(self) -> float:
        """Seconds of the planning stages, without the verification."""
        return sum(t for s, t in self.timings.items() if s != "coverage")


def _no_progress(stage: str, done: int, total: int) -> None:
    """Progress callback that shows nothing."""


def plan_part(
    mesh: InspectionMesh,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    software: str = "vantage",
    progress: Progress = _no_progress,
) -> PlanRun:
    """Plan the inspection of ``mesh`` with ``camera``: the paper's method, made strict, or
    (``settings.method == "cover"``) coverage-driven selection.

    The same mesh, camera and settings (seed included) give the same plan, byte for byte.
    """
    timings: dict[str, float] = {}

    @contextmanager
    def stage(name: str, steps: int = 1) -> Iterator[None]:
        progress(name, 0, steps)
        start = time.perf_counter()
        yield
        timings[name] = time.perf_counter() - start
        progress(name, steps, steps)

    if settings.method == "cover":
        with stage("sample"):
            sample = cover_sample_stage(mesh, camera, settings)
        caster = RayCaster.for_mesh(mesh)
        with stage("cover"):
            cover = cover_stage(mesh, caster, sample, camera, settings)
        finished = finish_cover(
            mesh, caster, sample, cover, camera, settings, software=software, timer=stage
        )
        no_patches = np.zeros(len(sample), dtype=np.int64)
        return PlanRun(
            finished.plan, timings, sample, no_patches, finished.view_of_point, finished.coverage
        )
    with stage("sample"):
        sample = sample_stage(mesh, camera, settings)
    with stage("planar"):
        planar = planar_stage(sample, camera, settings)
    caster = RayCaster.for_mesh(mesh)
    patches: list[PatchSegmentation] = []
    views: list[list[PlacedView]] = []
    seconds = {"fov": 0.0, "viewpoints": 0.0}
    for patch in range(planar.k):
        start = time.perf_counter()
        patches.append(fov_stage(sample, planar, patch, camera, settings))
        middle = time.perf_counter()
        views.append(views_stage(caster, sample, planar, patch, patches[-1], camera, settings))
        seconds["fov"] += middle - start
        seconds["viewpoints"] += time.perf_counter() - middle
        progress("fov", patch + 1, planar.k)
    timings.update(seconds)
    finished = finish_stage(
        mesh,
        caster,
        sample,
        planar,
        patches,
        views,
        camera,
        settings,
        software=software,
        timer=stage,
    )
    return PlanRun(
        finished.plan, timings, sample, planar.labels, finished.view_of_point, finished.coverage
    )


def sample_stage(
    mesh: InspectionMesh, camera: CameraModel, settings: PlanSettings
) -> SurfaceSample:
    """Stage "sample": the Poisson-disk planning sample of the part."""
    density = planning_density(camera, settings.points_per_fov)
    return poisson_disk_sample(mesh, density, seed=derive_seed(settings.seed, _SAMPLE))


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
    seed = derive_seed(settings.seed, _PLANAR)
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
        seed=derive_seed(settings.seed, _FOV, patch),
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
        seed=derive_seed(settings.seed, _OCCLUSION, patch),
    )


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
        seed=derive_seed(settings.seed, _COVER_SAMPLE),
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
        mesh, settings.verify_points_per_mm2 * 1e6, seed=derive_seed(settings.seed, _CHECK)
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
        seed=derive_seed(settings.seed, _ANCHORS),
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
) -> RegionCover:
    """Stage "cover", one shard: the views of region ``region`` (candidates, coverage matrix,
    set cover and repair; `core.viewpoints.coverage_plan.plan_region`). ``split``, when
    given, is `cover_split` of the same inputs."""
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
        seed=derive_seed(settings.seed, _ANCHORS),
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


def cover_stage(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    camera: CameraModel,
    settings: PlanSettings,
) -> CoverPlan:
    """Stage "cover" in process: every region shard in turn (their compiled kernels use every
    core), then the merge; the cluster runs the same shards as tasks on many workers."""
    split = cover_split(mesh, sample, settings)
    covers = [
        cover_shard_stage(mesh, caster, sample, region, camera, settings, split=split)
        for region in range(cover_region_count(mesh, settings))
    ]
    return cover_merge_stage(mesh, caster, sample, covers, camera, settings, check=split.check)


@dataclass
class Finished:
    """What the last stage produces: the plan and the arrays behind its pictures."""

    plan: Plan
    view_of_point: np.ndarray  # (n,), viewpoint id per sample point
    coverage: CoverageReport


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
    timer: Callable[..., AbstractContextManager[None]] = _untimed,
) -> Finished:
    """Stages "regions" and "coverage", joined over every patch's viewpoints: the plan."""
    max_inc = math.radians(settings.max_incidence_deg)
    density = planning_density(camera, settings.points_per_fov)
    points, normals = sample.points, sample.normals
    placed = [view for patch_views in views for view in patch_views]
    positions = np.array([p.position for p in placed])
    directions = np.array([p.direction for p in placed])

    ups = up_vectors(directions)
    regions, order, coverage = _order_and_verify(
        mesh, caster, positions, directions, ups, camera, settings, timer
    )

    view_of_point = np.empty(len(points), dtype=np.int64)
    patch_of_view = _patch_of_views(placed, planar.labels)
    for i, view in enumerate(placed):
        view_of_point[view.members] = i
    cv, pe = _final_cv_pe(points, normals, placed, view_of_point, camera, caster, density, max_inc)
    viewpoints = tuple(
        Viewpoint(
            id=i,
            position=_vec(view.position),
            direction=_vec(view.direction),
            up=_vec(ups[i]),
            focus_distance=camera.standoff_m,
            region=regions.name_of(i),
            order=int(order[i]),
            planar_patch=int(patch_of_view[i]),
            points=len(view.members),
            hidden_points=view.hidden,
            tilt_deg=round(math.degrees(view.theta_rad), 6),
        )
        for i, view in enumerate(placed)
    )
    metrics = PlanMetrics(
        viewpoints=len(viewpoints),
        planar_patches=planar.k,
        sample_points=len(points),
        coverage=round(coverage.coverage, 6),
        uncovered_mm2=round(coverage.uncovered_m2 * 1e6, 3),
        constraint_violation=round(cv, 6),
        packing_efficiency=round(pe, 6),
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
    plan = Plan(
        software=software,
        part=_part_info(mesh),
        camera=camera,
        settings=settings,
        viewpoints=viewpoints,
        metrics=metrics,
    )
    return Finished(plan, view_of_point, coverage)


def _order_and_verify(
    mesh: InspectionMesh,
    caster: RayCaster,
    positions: np.ndarray,
    directions: np.ndarray,
    ups: np.ndarray,
    camera: CameraModel,
    settings: PlanSettings,
    timer: Callable[..., AbstractContextManager[None]],
) -> tuple[Regions, np.ndarray, CoverageReport]:
    """Stages "regions" (regions and visiting order) and "coverage" (the verified coverage,
    with the plan's footprint), shared by both planning methods."""
    with timer("regions"):
        regions = assign_regions(
            positions, directions, k=settings.regions, seed=derive_seed(settings.seed, _REGIONS)
        )
        order = traversal_order(positions, directions, regions, band_m=camera.fov_radius_m)
    with timer("coverage"):
        coverage = verify_views(mesh, caster, positions, directions, ups, camera, settings)
    return regions, order, coverage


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
    incidence limit on the independent verification sample. The one place a plan's coverage
    check is assembled: the planner, a rebuilt plan's pictures and the robot bridge use it."""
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
    return derive_seed(settings.seed, _VERIFY)


def verification_sample(mesh: InspectionMesh, settings: PlanSettings) -> SurfaceSample:
    """The independent sample a plan's coverage is verified on (the executed run's, too)."""
    return uniform_sample(
        mesh, settings.verify_points_per_mm2 * 1e6, seed=verification_seed(settings)
    )


def finish_cover(
    mesh: InspectionMesh,
    caster: RayCaster,
    sample: SurfaceSample,
    cover: CoverPlan,
    camera: CameraModel,
    settings: PlanSettings,
    *,
    software: str,
    timer: Callable[..., AbstractContextManager[None]] = _untimed,
) -> Finished:
    """Stages "regions" and "coverage" of the cover method: the plan, with blind spots.

    The same regions, visiting order and verification as `finish_stage`, with the plan's
    footprint and rolls. Uncovered verification points are then split into *blind* ones, which
    no camera at the stand-off can image (`blind_mask`), and the rest, which the plan left out.
    """
    max_inc = math.radians(settings.max_incidence_deg)
    positions, directions, ups = cover.positions, cover.directions, cover.ups
    regions, order, coverage = _order_and_verify(
        mesh, caster, positions, directions, ups, camera, settings, timer
    )
    with timer("coverage"):
        missed = np.flatnonzero(~coverage.covered)
        normals = mesh.face_normals[_faces_of(caster, coverage.points[missed])]
        blind = blind_mask(
            coverage.points[missed], normals, camera, caster, max_incidence_rad=max_inc
        )
    per_point_mm2 = coverage.area_m2 * 1e6 / max(coverage.samples, 1)
    blind_mm2 = round(float(blind.sum()) * per_point_mm2, 3)
    uncovered_mm2 = round(coverage.uncovered_m2 * 1e6, 3)

    view_of_point = cover.view_of_point
    points, sample_normals = sample.points, sample.normals
    imaged = paired_view_masks(
        positions[view_of_point],
        directions[view_of_point],
        points,
        sample_normals,
        camera,
        max_incidence_rad=max_inc,
        footprint=settings.footprint,
        ups=ups[view_of_point],
    ).imaged
    imaged &= caster.line_of_sight(positions[view_of_point], points)
    k = len(positions)
    counts = np.bincount(view_of_point, minlength=k)
    inside = np.bincount(view_of_point, weights=imaged, minlength=k)
    width, height = camera.footprint_m
    area = camera.fov_area_m2 if settings.footprint == "circle" else width * height
    density = len(points) / mesh.area_m2
    cv = float(np.sum(counts - inside) / max(len(points), 1))
    pe = float(np.mean(inside / (density * area))) if k else 0.0
    viewpoints = tuple(
        Viewpoint(
            id=i,
            position=_vec(positions[i]),
            direction=_vec(directions[i]),
            up=_vec(ups[i]),
            focus_distance=camera.standoff_m,
            region=regions.name_of(i),
            order=int(order[i]),
            planar_patch=0,
            points=int(counts[i]),
            tilt_deg=round(math.degrees(float(cover.tilt_rad[i])), 6),
        )
        for i in range(k)
    )
    metrics = PlanMetrics(
        viewpoints=k,
        planar_patches=0,
        sample_points=len(points),
        coverage=round(coverage.coverage, 6),
        uncovered_mm2=uncovered_mm2,
        constraint_violation=round(cv, 6),
        packing_efficiency=round(pe, 6),
        planar_iterations=0,
        planar_tried_k=(),
        fov_iterations=0,
        patches=(),
        occluded_viewpoints=(),
        occlusion_splits=0,
        candidates=cover.candidates,
        blind_mm2=blind_mm2,
        unplanned_mm2=round(max(uncovered_mm2 - blind_mm2, 0.0), 3),
    )
    plan = Plan(
        software=software,
        part=_part_info(mesh),
        camera=camera,
        settings=settings,
        viewpoints=viewpoints,
        metrics=metrics,
    )
    return Finished(plan, view_of_point, coverage)


def _faces_of(caster: RayCaster, points: np.ndarray) -> np.ndarray:
    """The face each point lies on (nearest face)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    return caster.closest_faces(points)


def _patch_of_views(placed: list[PlacedView], patch_labels: np.ndarray) -> np.ndarray:
    """The planar patch each viewpoint's segment came from."""
    return np.array([int(patch_labels[v.members[0]]) for v in placed], dtype=np.int64)


def _final_cv_pe(
    points: np.ndarray,
    normals: np.ndarray,
    placed: list[PlacedView],
    view_of_point: np.ndarray,
    camera: CameraModel,
    caster: RayCaster,
    density: float,
    max_inc: float,
) -> tuple[float, float]:
    """Eqs. 4 and 5 over the final segments, each against the viewpoint actually chosen."""
    positions = np.array([p.position for p in placed])[view_of_point]
    directions = np.array([p.direction for p in placed])[view_of_point]
    imaged = paired_view_masks(
        positions, directions, points, normals, camera, max_incidence_rad=max_inc
    ).imaged
    imaged &= caster.line_of_sight(positions, points)
    k = len(placed)
    counts = np.bincount(view_of_point, minlength=k)
    inside = np.bincount(view_of_point, weights=imaged, minlength=k)
    cv = float(np.mean((counts - inside) / counts))
    pe = float(np.mean(inside / (density * camera.fov_area_m2)))
    return cv, pe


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
