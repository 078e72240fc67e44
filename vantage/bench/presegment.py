"""The pre-segmentation benchmark: each part planned without and with region growing."""

from __future__ import annotations

from typing import Any

from common.camera import CameraModel
from common.models import PlanSettings
from vantage.bench.parts import bench_parts

__all__ = ["bench_presegment"]

#: Metrics compared with and without pre-segmentation, as bench rows name them.
_PRESEGMENT_KEYS = (
    "planar_patches",
    "viewpoints",
    "packing_efficiency",
    "constraint_violation",
    "coverage",
    "planar_iterations",
    "planning_seconds",
)


def bench_presegment(
    specs: list[Any], camera: CameraModel, settings: PlanSettings
) -> list[dict[str, Any]]:
    """Plan each part without and with region-growing pre-segmentation (paper section 4.2).

    One row per part: the metrics of both plans side by side and the gain (fewer viewpoints,
    higher packing efficiency are positive). Only ``presegment`` differs between the plans.
    """
    without = bench_parts(specs, camera, settings.model_copy(update={"presegment": "none"}))
    grown = settings.model_copy(update={"presegment": "region_growing"})
    with_ = bench_parts(specs, camera, grown)
    rows = []
    for a, b in zip(without, with_, strict=True):
        rows.append(
            {
                "part": a["part"],
                "without": {key: a[key] for key in _PRESEGMENT_KEYS},
                "with": {key: b[key] for key in _PRESEGMENT_KEYS},
                "viewpoints_saved": a["viewpoints"] - b["viewpoints"],
                "packing_efficiency_gain": round(
                    b["packing_efficiency"] - a["packing_efficiency"], 6
                ),
            }
        )
    return rows
