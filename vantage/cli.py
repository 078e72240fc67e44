"""The ``vantage`` command: plan a part, benchmark the planner.

Heavy libraries (open3d, scikit-learn, scikit-optimize) are imported only by the commands that
need them, so ``vantage --help`` answers at once.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from common.errors import VantageError

if TYPE_CHECKING:
    from common.models import PlanSettings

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
        "--presegment",
        choices=["none", "region-growing"],
        default="none",
        help="grow smooth faces over normals and curvature first and run stage 1 within "
        "each, so no patch straddles an edge (default: none, the paper's method)",
    )
    parser.add_argument(
        "--planar-restarts",
        type=int,
        default=1,
        help="stage-1 k-means++ initialisations tried per K (default: 1, the paper's method)",
    )
    parser.add_argument(
        "--repair",
        action="store_true",
        help="drop degenerate and duplicate faces instead of refusing the mesh",
    )
    parser.add_argument(
        "--method",
        choices=["paper", "cover"],
        default="paper",
        help="paper: the paper's segmentation (default); cover: coverage-driven set cover",
    )
    parser.add_argument(
        "--footprint",
        choices=["circle", "square"],
        default="circle",
        help="what a view images: the FOV circle (default) or the square ROI (--method cover)",
    )
    parser.add_argument(
        "--ilp-seconds",
        type=float,
        default=0.0,
        help="with --method cover: time limit of the ILP polish (default: 0, skipped)",
    )
    parser.add_argument(
        "--region-mm2",
        type=float,
        default=4000.0,
        help="with --method cover: surface area per region shard, which cluster workers plan "
        "side by side; each shard boundary costs a few views (default: 4000)",
    )


def plan_settings(args: argparse.Namespace) -> PlanSettings:
    """The `PlanSettings` the options of `_add_plan_options` ask for."""
    from common.models import PlanSettings

    return PlanSettings(
        seed=args.seed,
        search=args.search,
        points_per_fov=args.points_per_fov,
        max_incidence_deg=args.max_incidence_deg,
        regions=args.regions,
        presegment=args.presegment.replace("-", "_"),
        planar_restarts=args.planar_restarts,
        method=args.method,
        footprint=args.footprint,
        ilp_seconds=args.ilp_seconds,
        cover_region_mm2=args.region_mm2,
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
    plan.add_argument("--scene", type=Path, help="Foxglove scene (MCAP) of the plan to write")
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
    bench.add_argument(
        "--generated",
        action="store_true",
        help="plan the generated parts the planner was not tuned on (twisted blade, bracket "
        "with holes, channel, torus, blind-hole block) instead of the paper's",
    )
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument(
        "--presegment",
        action="store_true",
        help="plan every part without and with region-growing pre-segmentation, side by side",
    )
    bench.add_argument(
        "--planar-restarts",
        type=int,
        default=1,
        help="stage-1 k-means++ initialisations tried per K (default: 1)",
    )
    bench.add_argument(
        "--methods",
        help="compare planning methods side by side, e.g. paper,cover (default: paper only)",
    )
    bench.add_argument(
        "--footprints",
        help="with --methods: footprints to compare, e.g. circle,square (default: circle)",
    )
    bench.add_argument(
        "--cluster",
        action="store_true",
        help="benchmark a local cluster instead: plan time per segmenter count, queue "
        "overhead, small-job throughput, plan equal to the in-process one",
    )
    bench.add_argument(
        "--segmenters",
        default="1,2",
        help="with --cluster: comma-separated segmenter counts to run (default: 1,2)",
    )
    bench.add_argument(
        "--part",
        default="hollow_cylinder",
        help="with --cluster: the part to time (default: hollow_cylinder)",
    )
    bench.add_argument(
        "--tiny-jobs",
        type=int,
        default=10,
        help="with --cluster: small jobs submitted at once for throughput (default: 10)",
    )
    bench.add_argument(
        "--log-dir", type=Path, help="with --cluster: keep each cluster process's log here"
    )
    bench.add_argument(
        "--audit",
        action="store_true",
        help="with --cluster: every process records to MCAP (compare with and without)",
    )

    camera = sub.add_parser("camera", help="show a camera's derived optics")
    camera.add_argument("camera", nargs="?", default="paper")

    _add_cluster_commands(sub)
    return parser


def _add_bus_options(parser: argparse.ArgumentParser) -> None:
    """Where the bus is: the router endpoint, the namespace, an optional zenoh config file."""
    parser.add_argument(
        "--connect",
        default=None,
        help="router endpoint (default: tcp/127.0.0.1:7447, or the endpoints "
        "of --zenoh-config when given)",
    )
    parser.add_argument(
        "--namespace",
        default="default",
        help="key namespace: vantage/<namespace>/... (default: default)",
    )
    parser.add_argument("--zenoh-config", type=Path, help="zenoh JSON5 config file")


def _add_cluster_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    router = sub.add_parser("router", help="run a zenoh router (single-host deployments)")
    router.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint to listen on (default: tcp/127.0.0.1:7447, or the "
        "endpoints of --zenoh-config when given)",
    )
    router.add_argument("--zenoh-config", type=Path, help="zenoh JSON5 router config file")

    disp = sub.add_parser("dispatcher", help="run the job queue")
    _add_bus_options(disp)
    disp.add_argument("--data-dir", type=Path, default=Path(".vantage/queue"))
    disp.add_argument("--lease-ttl-s", type=float, default=30.0)
    disp.add_argument("--max-attempts", type=int, default=3)
    disp.add_argument("--audit-dir", type=Path, help="record every exchange to MCAP here")

    worker = sub.add_parser("worker", help="run a stage worker")
    worker.add_argument("kind", choices=["segmenter", "viewpoint", "robot_bridge"])
    _add_bus_options(worker)
    worker.add_argument("--audit-dir", type=Path, help="record every exchange to MCAP here")
    worker.add_argument("--worker-id", help="name (default: <kind>-<host>); the pid is appended")
    worker.add_argument(
        "--heartbeat-s",
        type=float,
        default=1.0,
        help="longest interval between heartbeats (capped at TTL/4)",
    )
    worker.add_argument(
        "--task-delay-ms", type=int, default=0, help="drills only: add this delay to every task"
    )
    bridge = worker.add_argument_group("robot_bridge")
    bridge.add_argument("--cell", default="cell-0", help="cell name on the bus (robot/<cell>/...)")
    bridge.add_argument(
        "--state-dir",
        type=Path,
        default=Path(".vantage/robot"),
        help="the cell's journal of done steps and its images",
    )
    bridge.add_argument(
        "--speedup",
        type=float,
        default=20.0,
        help="simulated seconds per second of the simulated cell (inf: instant)",
    )

    up = sub.add_parser("up", help="run router, dispatcher and workers on loopback until Ctrl-C")
    _add_group_options(up)

    run = sub.add_parser(
        "run",
        help="up + submit + wait + shut down: plan a part on a local "
        "cluster (same options and plan file as `plan`)",
    )
    run.add_argument("part")
    run.add_argument("--units", choices=["mm", "cm", "m", "in"])
    _add_plan_options(run)
    _add_group_options(run)
    run.add_argument("--out", type=Path, default=Path("plan.json"))
    run.add_argument("--plot", type=Path)
    run.add_argument("--scene", type=Path, help="Foxglove scene (MCAP) of the plan to write")
    run.add_argument("--quiet", action="store_true")
    _add_execute_options(run)
    run.add_argument("--images", type=Path, help="with --execute: copy the captured images here")

    submit = sub.add_parser("submit", help="submit a part to a running cluster")
    submit.add_argument("part")
    submit.add_argument("--units", choices=["mm", "cm", "m", "in"])
    _add_plan_options(submit)
    _add_bus_options(submit)
    submit.add_argument("--idempotency-key")
    submit.add_argument("--wait", action="store_true", help="follow progress, write the plan")
    submit.add_argument("--out", type=Path, default=Path("plan.json"))
    submit.add_argument("--quiet", action="store_true")
    _add_execute_options(submit)

    for name, text in (
        ("status", "show a job's state"),
        ("result", "write a job's plan"),
        ("cancel", "cancel a job"),
    ):
        cmd = sub.add_parser(name, help=text)
        cmd.add_argument("job_id")
        _add_bus_options(cmd)
        if name == "result":
            cmd.add_argument("--out", type=Path, default=Path("plan.json"))

    reach = sub.add_parser(
        "reach",
        help="which viewpoints of a plan a UR5e cell reaches without collisions, and "
        "the cycle time in the paper's and a TSP order",
    )
    reach.add_argument("plan", type=Path)
    reach.add_argument(
        "--turntable",
        type=int,
        default=1,
        help="turntable stops, evenly spaced (default: 1, no turntable)",
    )
    reach.add_argument(
        "--fixture-mm",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="fixture top (where the part stands) in the robot base, mm (default: 450 0 300, "
        "a 300 mm pedestal)",
    )
    reach.add_argument(
        "--flip",
        action="store_true",
        help="add a second setup, the part turned over onto its top face, for the viewpoints "
        "the upright setup cannot reach (its bottom face, mostly)",
    )
    reach.add_argument(
        "--setup-change-s",
        type=float,
        default=30.0,
        help="time to turn the part over and reseat it, arm parked at home (default: 30 s, "
        "an assumption)",
    )
    reach.add_argument(
        "--part", help="the part the plan was made for (default: the plan's part name)"
    )
    reach.add_argument("--units", choices=["mm", "cm", "m", "in"])
    reach.add_argument(
        "--no-collision",
        action="store_true",
        help="skip collision checks (arm and camera against part, fixture, table, itself)",
    )
    reach.add_argument("--json", action="store_true")

    audit = sub.add_parser("audit", help="read audit trails (MCAP files or folders)")
    audit_sub = audit.add_subparsers(dest="audit_command", required=True)
    tl = audit_sub.add_parser("timeline", help="a job's merged, time-ordered story")
    tl.add_argument("files", nargs="+", type=Path)
    tl.add_argument("--job", help="job id (default: list the jobs found)")
    tl.add_argument("--json", action="store_true", help="print JSON instead of a table")

    scene = audit_sub.add_parser("export-scene", help="a plan's Foxglove scene (MCAP)")
    scene.add_argument("plan", type=Path, help="the plan JSON")
    scene.add_argument("--part", required=True, help="the part it was planned for")
    scene.add_argument("--units", choices=["mm", "cm", "m", "in"])
    scene.add_argument("--job", help="job id to note in the scene's metadata")
    scene.add_argument("--out", type=Path, default=Path("scene.mcap"))

    rec = audit_sub.add_parser("recover", help="rewrite an unfinished file as a valid one")
    rec.add_argument("file", type=Path)
    rec.add_argument("--out", type=Path, help="default: FILE with .recovered.mcap")

    replay = sub.add_parser(
        "replay", help="re-run a recorded job and check it, or republish it onto the bus"
    )
    replay.add_argument("files", nargs="+", type=Path)
    replay.add_argument("--job", help="the job (required with --verify)")
    mode = replay.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--verify",
        action="store_true",
        help="re-run through the in-process planner and compare every result",
    )
    mode.add_argument(
        "--republish",
        action="store_true",
        help="send the recorded requests again, with their timing, to --namespace",
    )
    replay.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    replay.add_argument(
        "--events", action="store_true", help="with --republish, also publish the recorded events"
    )
    _add_bus_options(replay)

    dead = sub.add_parser("dead-letters", help="list tasks that failed every attempt")
    _add_bus_options(dead)
    dead.add_argument("--redrive", metavar="TASK_ID", help="give a dead task new attempts")


def _add_execute_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("execution on the cell")
    group.add_argument(
        "--execute", action="store_true", help="drive the plan on the (simulated) UR5e cell"
    )
    group.add_argument(
        "--order",
        choices=["paper", "tsp"],
        default="paper",
        help="visiting order: the plan's regions, or the shortest joint-space tour",
    )
    group.add_argument(
        "--turntable-stops", type=int, default=8, help="turntable angles to try (1: none)"
    )
    group.add_argument("--image-px", type=int, default=256, help="simulated image side (px)")
    group.add_argument(
        "--path-check",
        choices=["report", "refuse"],
        default="report",
        help="a move between stops that collides: report it, or leave its stop out",
    )
    group.add_argument(
        "--execution",
        type=Path,
        help="where the execution report goes (default: execution.json beside --out)",
    )


def _add_group_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, help="launch config (see deploy/local.toml); options given here win"
    )
    parser.add_argument("--segmenters", type=int, default=None, help="default: 2")
    parser.add_argument(
        "--port",
        type=int,
        default=None,
        help="router port on 127.0.0.1 (default: 7447 for up, a free one for run)",
    )
    parser.add_argument("--namespace", default=None, help="default: default")
    parser.add_argument("--data-dir", type=Path, default=None)
    parser.add_argument(
        "--audit-dir",
        type=Path,
        default=None,
        help="every process records its bus traffic to MCAP files here",
    )
    parser.add_argument(
        "--robot-dir",
        type=Path,
        default=None,
        help="the robot bridge's journal and images (default: a temporary directory for run)",
    )
    parser.add_argument(
        "--speedup",
        type=float,
        default=None,
        help="simulated cell seconds per second (default: 20)",
    )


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
        from vantage import commands

        return commands.run(args)
    except VantageError as exc:
        print(f"vantage: error: {exc}", file=sys.stderr)
        return 2


def _plan(args: argparse.Namespace) -> int:
    """``vantage plan``: plan one part, write the plan (and picture), print the metrics."""
    from common.camera import load_camera
    from common.version import __version__
    from core.parts import load_source, part_source
    from core.pipeline import plan_part
    from vantage.progress import stage_progress

    source = part_source(args.part, args.units)
    mesh = load_source(source, repair=args.repair)
    camera = load_camera(args.camera)
    settings = plan_settings(args)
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
    if args.scene:
        from core.scene import export_scene

        export_scene(run, mesh, args.scene)
    from vantage.commands import summary_line

    m = run.plan.metrics
    print(summary_line(run.plan, run.planning_seconds))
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
