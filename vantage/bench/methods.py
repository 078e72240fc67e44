"""The methods benchmark: each part planned per method and footprint, against the covering bound."""

from __future__ import annotations

import math
from typing import Any

from common.camera import CameraModel
from common.models import PlanSettings
from core.pipeline import plan_part
from vantage.bench.parts import load_spec

__all__ = ["COVERING_DENSITY", "bench_methods", "covering_bound", "summary_by_method"]

#: Thinnest covering density of the plane: 2π/√27 for equal circles (Kershner 1939); squares
#: tile, so 1.
COVERING_DENSITY = {"circle": 2 * math.pi / math.sqrt(27), "square": 1.0}


def covering_bound(area_m2: float, camera: CameraModel, footprint: str) -> float:
    """Views a flat surface of ``area_m2`` needs at least: covering density × area / footprint
    area (1.2092 × A / (π r²) for the circle, A / (w h) for the square)."""
    width, height = camera.footprint_m
    each = camera.fov_area_m2 if footprint == "circle" else width * height
    return COVERING_DENSITY[footprint] * area_m2 / each


def bench_methods(
    specs: list[Any],
    camera: CameraModel,
    settings: PlanSettings,
    methods: tuple[str, ...],
    footprints: tuple[str, ...],
) -> list[dict[str, Any]]:
    """Plan each part with each method and footprint (the paper method with the circle only);
    one row per plan: viewpoints, viewpoints per covering bound, verified coverage, time."""
    rows = []
    for spec in specs:
        mesh = load_spec(spec)
        for method in methods:
            for footprint in footprints:
                if method == "paper" and footprint != "circle":
                    continue
                plan_settings = settings.model_copy(
                    update={"method": method, "footprint": footprint}
                )
                run = plan_part(mesh, camera, plan_settings)
                m = run.plan.metrics
                bound = covering_bound(mesh.area_m2, camera, footprint)
                rows.append(
                    {
                        "part": mesh.name,
                        "method": method,
                        "footprint": footprint,
                        "area_mm2": round(mesh.area_m2 * 1e6, 1),
                        "viewpoints": m.viewpoints,
                        "covering_bound": round(bound, 2),
                        "viewpoints_per_bound": round(m.viewpoints / bound, 3),
                        "coverage": m.coverage,
                        "uncovered_mm2": m.uncovered_mm2,
                        "blind_mm2": m.blind_mm2,
                        "candidates": m.candidates,
                        "seconds": {k: round(v, 4) for k, v in run.timings.items()},
                        "planning_seconds": round(run.planning_seconds, 4),
                    }
                )
    return rows


def summary_by_method(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per method and footprint: total viewpoints, least coverage, slowest plan."""
    out: dict[str, Any] = {}
    for r in rows:
        entry = out.setdefault(
            f"{r['method']}/{r['footprint']}",
            {"viewpoints": 0, "min_coverage": 1.0, "max_planning_seconds": 0.0},
        )
        entry["viewpoints"] += r["viewpoints"]
        entry["min_coverage"] = min(entry["min_coverage"], r["coverage"])
        entry["max_planning_seconds"] = max(entry["max_planning_seconds"], r["planning_seconds"])
    return out
