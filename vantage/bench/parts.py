"""The parts benchmark: plan each part once, its metrics and stage timings per row."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from common.camera import CameraModel
from common.models import PlanSettings
from core.parts import PAPER_VIEWPOINTS
from core.pipeline import STAGES, plan_part

if TYPE_CHECKING:
    from common.mesh import InspectionMesh

__all__ = ["bench_parts", "load_spec", "warm_up"]


def load_spec(spec: Any) -> InspectionMesh:
    """The mesh of a part spec: a generator to call or a manifest entry to load."""
    return spec() if callable(spec) else spec.load()


def bench_parts(
    specs: list[Any], camera: CameraModel, settings: PlanSettings
) -> list[dict[str, Any]]:
    """Plan each part once and return one row of metrics and stage timings per part."""
    rows = []
    for spec in specs:
        mesh = load_spec(spec)
        run = plan_part(mesh, camera, settings)
        m = run.plan.metrics
        paper = PAPER_VIEWPOINTS.get(mesh.name)
        rows.append(
            {
                "part": mesh.name,
                "faces": len(mesh.faces),
                "area_mm2": round(mesh.area_m2 * 1e6, 1),
                "points": m.sample_points,
                "planar_patches": m.planar_patches,
                "viewpoints": m.viewpoints,
                "paper_viewpoints": paper,
                "viewpoints_vs_paper": round(m.viewpoints / paper, 3) if paper else None,
                "packing_efficiency": m.packing_efficiency,
                "constraint_violation": m.constraint_violation,
                "coverage": m.coverage,
                "uncovered_mm2": m.uncovered_mm2,
                "planar_iterations": m.planar_iterations,
                "fov_iterations": m.fov_iterations,
                "seconds": {s: round(run.timings[s], 4) for s in STAGES},
                "planning_seconds": round(run.planning_seconds, 4),
            }
        )
    return rows


def warm_up(camera: CameraModel, settings: PlanSettings) -> None:
    """Plan a tiny part once per method so lazy loading (and the cover method's compiled
    kernels, loaded from numba's cache or compiled) is not charged to the first benchmarked
    part."""
    from core.shapes import regular_polygon

    tiny = regular_polygon(6, 400e-6, name="warm-up")
    plan_part(tiny, camera, settings)
    plan_part(tiny, camera, settings.model_copy(update={"method": "cover"}))
