"""The Table 2 benchmark: the paper's BO vs exponential search on flat regular polygons."""

from __future__ import annotations

import math
from typing import Any

from common.camera import CameraModel

__all__ = ["bench_table2"]


def bench_table2(
    camera: CameraModel, *, seed: int, shapes: tuple[str, ...] | None = None
) -> list[dict[str, Any]]:
    """Rebuild the paper's Table 2: BO vs exponential search on flat regular polygons.

    Each shape is sampled at 100 points per FOV circle; the camera keeps the paper's optics but
    its magnification is changed to give the table's FOV area.
    """
    from common.sampling import planning_density, poisson_disk_sample
    from core.segmentation.fov import FovSettings, score, segment_patch
    from core.shapes import TABLE2, regular_polygon

    rows = []
    for name, sides, area_mm2, fov_mm2 in TABLE2:
        if shapes is not None and name not in shapes:
            continue
        diameter_m = 2 * math.sqrt(fov_mm2 / math.pi) * 1e-3
        footprint = camera.roi_width_px * camera.pixel_pitch_m
        cam = camera.model_copy(update={"magnification": footprint / diameter_m})
        mesh = regular_polygon(sides, area_mm2 * 1e-6, name=name)
        density = planning_density(cam)
        sample = poisson_disk_sample(mesh, density, seed=seed)
        row: dict[str, Any] = {
            "shape": name,
            "area_mm2": area_mm2,
            "fov_mm2": fov_mm2,
            "points": len(sample),
        }
        for method in ("bo", "exp"):
            settings = FovSettings(
                density_per_m2=density, max_incidence_rad=math.radians(60), search=method
            )
            seg = segment_patch(sample.points, sample.normals, cam, settings, seed=seed)
            final = score(sample.points, sample.normals, seg.labels, cam, settings)
            row[method] = {
                "iterations": seg.iterations,
                "k": seg.k,
                "search_cv_percent": round(100 * seg.search_cv, 3),
                "splits": seg.splits,
                "final_cv_percent": round(100 * final.cv, 3),
                "packing_efficiency": round(seg.pe, 4),
            }
        rows.append(row)
    return rows
