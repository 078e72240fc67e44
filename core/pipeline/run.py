"""`plan_part`: the whole pipeline in one process, timed step by step."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from common.camera import CameraModel
from common.coverage import CoverageReport
from common.mesh import InspectionMesh
from common.models import Plan, PlanSettings
from common.raycast import RayCaster
from common.sampling import SurfaceSample
from core.pipeline.cover import cover_region_count, cover_sample_stage, cover_stage
from core.pipeline.finish import Finished, Timer, finish_cover, finish_stage
from core.pipeline.paper import fov_stage, planar_stage, sample_stage, views_stage
from core.segmentation.fov import PatchSegmentation
from core.stages import timed_steps
from core.viewpoints.occlusion import PlacedView

__all__ = ["COVER_STAGES", "STAGES", "PlanRun", "Progress", "plan_part"]

#: Timed steps of the paper method, in order, as reported in timings and progress.
STAGES = timed_steps("paper")

#: Timed steps of the cover method, in order.
COVER_STAGES = timed_steps("cover")

#: (stage, done, total); a step within a stage comes as ``"<stage>/<step>"`` (`cover_stage`).
Progress = Callable[[str, int, int], None]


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
        return _plan_cover(mesh, camera, settings, software, stage, timings, progress)
    return _plan_paper(mesh, camera, settings, software, stage, timings, progress)


def _plan_cover(
    mesh: InspectionMesh,
    camera: CameraModel,
    settings: PlanSettings,
    software: str,
    stage: Timer,
    timings: dict[str, float],
    progress: Progress,
) -> PlanRun:
    """`plan_part` of the cover method; the cover stage reports its regions and their steps."""
    with stage("sample"):
        sample = cover_sample_stage(mesh, camera, settings)
    caster = RayCaster.for_mesh(mesh)
    with stage("cover", cover_region_count(mesh, settings)):
        cover = cover_stage(mesh, caster, sample, camera, settings, progress=progress)
    finished = finish_cover(
        mesh, caster, sample, cover, camera, settings, software=software, timer=stage
    )
    no_patches = np.zeros(len(sample), dtype=np.int64)
    return _run(finished, timings, sample, no_patches)


def _plan_paper(
    mesh: InspectionMesh,
    camera: CameraModel,
    settings: PlanSettings,
    software: str,
    stage: Timer,
    timings: dict[str, float],
    progress: Progress,
) -> PlanRun:
    """`plan_part` of the paper method; the fov and viewpoints steps are timed over all patches."""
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
    return _run(finished, timings, sample, planar.labels)


def _run(
    finished: Finished, timings: dict[str, float], sample: SurfaceSample, patch_labels: np.ndarray
) -> PlanRun:
    """The `PlanRun` of a finished plan."""
    return PlanRun(
        finished.plan, timings, sample, patch_labels, finished.view_of_point, finished.coverage
    )
