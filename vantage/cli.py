"""The ``vantage`` command: plan a part, benchmark the planner.

Heavy libraries (open3d, scikit-learn, scikit-optimize) are imported only by the commands that
need them, so ``vantage --help`` answers at once.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common.errors import VantageError

__all__ = ["main"]


def _add_plan_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by every command that plans."""
    parser.add_argument(
        "--camera", default="paper", help="camera preset name or .json/.yaml file (default: paper)"
    )
    parser.add_argument(
        "--search",
        choices=["auto", "bo", "exp"],
        default="auto",
        help="stage-2 search for K (default: auto, chosen per patch)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument(
        "--points-per-fov",
        type=float,
        default=100.0,
        help="planning sample points per FOV circle (default: 100)",
    )
    parser.add_argument(
        "--max-incidence-deg",
        type=float,
        default=60.0,
        help="largest imaged angle between normal and view ray (default: 60)",
    )
    parser.add_argument("--regions", type=int, default=6, help="viewpoint regions (default: 6)")
    parser.add_argument(
        "--repair",
        action="store_true",
        help="drop degenerate and duplicate faces instead of refusing the mesh",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vantage", description="Plan robotic visual inspection of precision parts."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    plan = sub.add_parser("plan", help="plan the viewpoints that image a part completely")
    plan.add_argument(
        "part",
        help="mesh file (STL/OBJ/PLY), bundled part name (wing, ring, ...) "
        "or generated part (hollow_cylinder)",
    )
    plan.add_argument(
        "--units",
        choices=["mm", "cm", "m", "in"],
        help="units of the mesh file (required for files)",
    )
    _add_plan_options(plan)
    plan.add_argument("--out", type=Path, default=Path("plan.json"), help="plan JSON to write")
    plan.add_argument("--plot", type=Path, help="PNG picture of the plan to write")
    plan.add_argument("--quiet", action="store_true", help="no progress display")

    bench = sub.add_parser("bench", help="benchmark the planner on a set of parts")
    bench.add_argument(
        "--manifest", type=Path, help="parts manifest (default: the bundled paper parts)"
    )
    bench.add_argument("--parts", help="comma-separated part names to run (default: all)")
    bench.add_argument("--json", type=Path, dest="json_out", help="also write the results here")
    bench.add_argument(
        "--table2",
        action="store_true",
        help="rebuild the paper's Table 2 (BO vs exponential search)",
    )
    bench.add_argument(
        "--large",
        action="store_true",
        help="also plan a 100 000-triangle hollow cylinder of 24 000 mm²",
    )
    bench.add_argument("--seed", type=int, default=0)

    camera = sub.add_parser("camera", help="show a camera's derived optics")
    camera.add_argument("camera", nargs="?", default="paper")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``vantage`` console script."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "plan":
            return _plan(args)
        if args.command == "bench":
            from vantage.bench import run_bench

            return run_bench(args)
        if args.command == "camera":
            from common.camera import load_camera

            print(json.dumps(load_camera(args.camera).summary(), indent=2))
            return 0
    except VantageError as exc:
        print(f"vantage: error: {exc}", file=sys.stderr)
        return 2
    return 1


def _plan(args: argparse.Namespace) -> int:
    """``vantage plan``: plan one part, write the plan (and picture), print the metrics."""
    from common.camera import load_camera
    from common.models import PlanSettings
    from vantage import __version__
    from vantage.parts import load_source, part_source
    from vantage.pipeline import plan_part
    from vantage.progress import stage_progress

    source = part_source(args.part, args.units)
    mesh = load_source(source, repair=args.repair)
    camera = load_camera(args.camera)
    settings = PlanSettings(
        seed=args.seed,
        search=args.search,
        points_per_fov=args.points_per_fov,
        max_incidence_deg=args.max_incidence_deg,
        regions=args.regions,
    )
    with stage_progress(source.name, enabled=not args.quiet) as progress:
        run = plan_part(
            mesh, camera, settings, software=f"vantage {__version__}", progress=progress
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(run.plan.to_json())
    timing_path = args.out.with_suffix(".timings.json")
    timing_path.write_text(json.dumps({k: round(v, 4) for k, v in run.timings.items()}, indent=2))
    if args.plot:
        from vantage.plot import render_plan

        render_plan(run, mesh, args.plot)
    m = run.plan.metrics
    print(
        f"{source.name}: {m.viewpoints} viewpoints, {m.planar_patches} planar patches, "
        f"verified coverage {m.coverage:.2%} ({m.uncovered_mm2:.1f} mm² uncovered), "
        f"CV {m.constraint_violation:.4f}, PE {m.packing_efficiency:.3f}, "
        f"planned in {run.planning_seconds:.2f} s"
    )
    if m.occluded_viewpoints:
        print(
            f"warning: {len(m.occluded_viewpoints)} viewpoints stay partly occluded: "
            f"{list(m.occluded_viewpoints)}",
            file=sys.stderr,
        )
    print(f"wrote {args.out} and {timing_path}" + (f" and {args.plot}" if args.plot else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
