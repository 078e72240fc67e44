"""``vantage bench``: the planner's speed and quality per part, as a table and as JSON.

Timings are steady-state: a small warm-up plan runs first so that one-off costs (lazy library
loading, thread pools) are not charged to the first part. Interpreter start-up and imports are
excluded, as the targets ask.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from common.camera import CameraModel
from common.models import PlanSettings
from vantage.parts import PAPER_VIEWPOINTS, bundled_parts, read_manifest
from vantage.pipeline import STAGES, plan_part

__all__ = ["bench_parts", "bench_table2", "run_bench"]


def bench_parts(
    specs: list[Any], camera: CameraModel, settings: PlanSettings
) -> list[dict[str, Any]]:
    """Plan each part once and return one row of metrics and stage timings per part."""
    rows = []
    for spec in specs:
        mesh = spec() if callable(spec) else spec.load()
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


def bench_table2(
    camera: CameraModel, *, seed: int, shapes: tuple[str, ...] | None = None
) -> list[dict[str, Any]]:
    """Rebuild the paper's Table 2: BO vs exponential search on flat regular polygons.

    Each shape is sampled at 100 points per FOV circle; the camera keeps the paper's optics but
    its magnification is changed to give the table's FOV area.
    """
    from common.sampling import planning_density, poisson_disk_sample
    from services.segmenter.fov import FovSettings, score, segment_patch
    from vantage.shapes import TABLE2, regular_polygon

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
            )  # type: ignore[arg-type]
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


def _warm_up(camera: CameraModel, settings: PlanSettings) -> None:
    """Plan a tiny part once so lazy loading is not charged to the first benchmarked part."""
    from vantage.shapes import regular_polygon

    plan_part(regular_polygon(6, 400e-6, name="warm-up"), camera, settings)


def _console() -> Any:
    """A console wide enough for the tables even when output is piped."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=200)


def _print_table(title: str, columns: tuple[str, ...], cells: list[list[str]]) -> None:
    """Print one right-aligned rich table."""
    from rich.table import Table

    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="right")
    for row in cells:
        table.add_row(*row)
    _console().print(table)


def _print_parts(rows: list[dict[str, Any]]) -> None:
    columns = (
        "part",
        "points",
        "patches",
        "views",
        "paper",
        "×paper",
        "PE",
        "CV",
        "coverage",
        *STAGES,
        "plan s",
    )
    cells = [
        [
            r["part"],
            str(r["points"]),
            str(r["planar_patches"]),
            str(r["viewpoints"]),
            str(r["paper_viewpoints"] or "–"),
            f"{r['viewpoints_vs_paper']:.2f}" if r["viewpoints_vs_paper"] else "–",
            f"{r['packing_efficiency']:.3f}",
            f"{r['constraint_violation']:.4f}",
            f"{r['coverage']:.2%}",
            *(f"{r['seconds'][s]:.3f}" for s in STAGES),
            f"{r['planning_seconds']:.3f}",
        ]
        for r in rows
    ]
    _print_table("vantage bench: paper method, strict CV = 0 (seconds per stage)", columns, cells)


def _print_table2(rows: list[dict[str, Any]]) -> None:
    columns = (
        "shape",
        "area mm²",
        "FOV mm²",
        "points",
        "BO it",
        "BO K",
        "BO CV %",
        "exp it",
        "exp K",
        "exp CV %",
    )
    cells = [
        [
            r["shape"],
            f"{r['area_mm2']:.0f}",
            f"{r['fov_mm2']:.1f}",
            str(r["points"]),
            *(
                value
                for m in ("bo", "exp")
                for value in (
                    str(r[m]["iterations"]),
                    str(r[m]["k"]),
                    f"{r[m]['search_cv_percent']:.2f}",
                )
            ),
        ]
        for r in rows
    ]
    _print_table(
        "Table 2 rebuilt: BO vs exponential search (CV before the split repair)", columns, cells
    )


def run_bench(args: argparse.Namespace) -> int:
    """Run the benchmark the arguments ask for; print the table(s) and the JSON."""
    camera = CameraModel.preset("paper")
    settings = PlanSettings(seed=args.seed)
    specs: list[Any] = (
        read_manifest(args.manifest) if args.manifest else list(bundled_parts().values())
    )
    if args.parts:
        wanted = set(args.parts.split(","))
        specs = [s for s in specs if s.name in wanted]
    if args.large:
        from vantage.shapes import GENERATED

        specs.append(GENERATED["hollow_cylinder_100k"])
    _warm_up(camera, settings)
    result: dict[str, Any] = {"camera": camera.name, "seed": args.seed}
    rows = bench_parts(specs, camera, settings)
    result["parts"] = rows
    if rows:
        result["summary"] = {
            "max_planning_seconds": max(r["planning_seconds"] for r in rows),
            "min_coverage": min(r["coverage"] for r in rows),
            "max_constraint_violation": max(r["constraint_violation"] for r in rows),
            "max_viewpoints_vs_paper": max(
                (r["viewpoints_vs_paper"] for r in rows if r["viewpoints_vs_paper"]), default=None
            ),
            "median_planning_seconds": float(np.median([r["planning_seconds"] for r in rows])),
        }
        _print_parts(rows)
    if args.table2:
        result["table2"] = bench_table2(camera, seed=args.seed)
        _print_table2(result["table2"])
    text = json.dumps(result, indent=2)
    print(text)
    if args.json_out:
        args.json_out.write_text(text + "\n")
        print(f"wrote {args.json_out}", file=sys.stderr)
    return 0
