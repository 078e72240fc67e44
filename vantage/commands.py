"""The cluster commands of ``vantage``: router, dispatcher, worker, up, run, submit, status,
result, cancel, dead-letters. Imported only when one of them runs."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.bus import DEFAULT_ENDPOINT, BusConfig, open_bus
from common.errors import VantageError
from common.models import Plan
from common.wire import Event, ResultReply, WireError

if TYPE_CHECKING:
    from common.execution import ExecuteSettings
    from vantage.cluster import GroupSpec

__all__ = ["run", "write_plan"]


class CommandError(VantageError):
    """Raised when a cluster command cannot do what was asked (the message says why)."""


def run(args: argparse.Namespace) -> int:
    """Dispatch a parsed cluster command."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr
    )
    handler = {
        "router": _router,
        "dispatcher": _dispatcher,
        "worker": _worker,
        "up": _up,
        "run": _run,
        "submit": _submit,
        "status": _status,
        "result": _result,
        "cancel": _cancel,
        "dead-letters": _dead_letters,
        "audit": _audit,
        "reach": _reach,
        "replay": _replay,
    }[args.command]
    try:
        return handler(args)
    except WireError as exc:
        raise CommandError(exc.reply.message) from exc


def _bus(args: argparse.Namespace) -> BusConfig:
    """The bus options: an explicit --connect wins over the config file's endpoints."""
    config_file = getattr(args, "zenoh_config", None)
    if args.connect:
        connect: tuple[str, ...] = (args.connect,)
    else:
        connect = () if config_file else (DEFAULT_ENDPOINT,)
    return BusConfig(namespace=args.namespace, connect=connect, config_file=config_file)


def _router(args: argparse.Namespace) -> int:
    from vantage.cluster import run_router

    listen = tuple(args.listen or ([] if args.zenoh_config else [DEFAULT_ENDPOINT]))
    return run_router(listen, config_file=args.zenoh_config)


def _dispatcher(args: argparse.Namespace) -> int:
    from services.dispatcher.retry import RetryPolicy
    from services.dispatcher.service import DispatcherConfig, main

    return main(
        DispatcherConfig(
            bus=_bus(args),
            data_dir=args.data_dir,
            lease_ttl_s=args.lease_ttl_s,
            policy=RetryPolicy(max_attempts=args.max_attempts),
            audit_dir=args.audit_dir,
        )
    )


def _worker(args: argparse.Namespace) -> int:
    from common.worker import WorkerConfig, default_worker_id

    if args.kind == "segmenter":
        from services.segmenter.worker import STAGES, main
    elif args.kind == "viewpoint":
        from services.viewpoint.worker import STAGES, main
    else:
        from services.robot_bridge.worker import STAGES
    config = WorkerConfig(
        bus=_bus(args),
        kind=args.kind,
        stages=STAGES,
        worker_id=args.worker_id or default_worker_id(args.kind),
        task_delay_ms=args.task_delay_ms,
        heartbeat_s=args.heartbeat_s,
        audit_dir=args.audit_dir,
    )
    if args.kind == "robot_bridge":
        from services.robot_bridge.worker import BridgeConfig
        from services.robot_bridge.worker import main as bridge_main

        return bridge_main(
            BridgeConfig(config, cell=args.cell, state_dir=args.state_dir, speedup=args.speedup)
        )
    return main(config)


def _group_spec(
    args: argparse.Namespace,
    *,
    port: int | None,
    data_dir: Path | None,
    robot_dir: Path | None = None,
) -> GroupSpec:
    """The group to start: the --config file (if any), then the command-line options."""
    from vantage.cluster import GroupSpec

    overrides = {
        "port": port,
        "namespace": args.namespace,
        "data_dir": data_dir,
        "segmenters": args.segmenters,
        "audit_dir": args.audit_dir,
        "robot_dir": robot_dir,
        "speedup": args.speedup,
    }
    if args.config is not None:
        return GroupSpec.from_toml(args.config, **overrides)
    return GroupSpec(**{k: v for k, v in overrides.items() if v is not None})  # type: ignore[arg-type]


def _up(args: argparse.Namespace) -> int:
    from common.signals import wait_for_shutdown
    from vantage.cluster import LocalCluster

    spec = _group_spec(args, port=args.port, data_dir=args.data_dir, robot_dir=args.robot_dir)
    with LocalCluster(spec):
        print(
            f"cluster up on {spec.endpoint}, namespace {spec.namespace}, "
            f"{spec.segmenters} segmenters; Ctrl-C stops it",
            file=sys.stderr,
        )
        wait_for_shutdown()
    return 0


def _execute_settings(args: argparse.Namespace) -> ExecuteSettings | None:
    from common.execution import ExecuteSettings

    if not args.execute:
        return None
    return ExecuteSettings(
        order=args.order,
        turntable_stops=args.turntable_stops,
        image_px=args.image_px,
        path_check=args.path_check,
    )


def _run(args: argparse.Namespace) -> int:
    from vantage.cluster import LocalCluster, free_port

    with contextlib.ExitStack() as stack:

        def scratch(prefix: str) -> Path:
            return Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=prefix)))

        data_dir = args.data_dir or scratch("vantage-queue-")
        robot_dir = args.robot_dir or scratch("vantage-robot-")
        spec = _group_spec(
            args, port=args.port or free_port(), data_dir=data_dir, robot_dir=robot_dir
        )
        stack.enter_context(LocalCluster(spec))
        bus = BusConfig(namespace=spec.namespace, connect=(spec.endpoint,))
        result = _submit_and_wait(args, bus, key=None, audit_dir=args.audit_dir)
        captures = []
        if result.execution_json is not None:
            if args.images is not None:
                _copy_images(robot_dir, result.job_id, args.images)
            captures = _scene_captures(result, robot_dir)
    write_plan(
        result.plan_json,
        args.out,
        plot=args.plot,
        scene=args.scene,
        part=args.part,
        units=args.units,
        captures=captures,
    )
    _write_execution(result.execution_json, args)
    return 0


def _scene_captures(result: ResultReply, robot_dir: Path) -> list[Any]:
    """The executed job's captures for its Foxglove scene: pose, time and image of each step."""
    from common.execution import ExecutionReport
    from core.scene import SceneCapture

    assert result.execution_json is not None
    report = ExecutionReport.model_validate_json(result.execution_json)
    views = {v.id: v for v in Plan.model_validate_json(result.plan_json).viewpoints}
    captures = []
    for step in report.steps:
        found = sorted(robot_dir.glob(f"cell-*/images/{result.job_id}/{step.image}"))
        if found:
            v = views[step.viewpoint_id]
            captures.append(
                SceneCapture(step.time_ns, v.position, v.direction, v.up, found[0].read_bytes())
            )
    return captures


def _copy_images(robot_dir: Path, job_id: str, target: Path) -> None:
    """Copy a job's captured images out of the bridges' state directories."""
    target.mkdir(parents=True, exist_ok=True)
    for png in sorted(robot_dir.glob(f"cell-*/images/{job_id}/*.png")):
        shutil.copy2(png, target / png.name)


def _write_execution(execution_json: str | None, args: argparse.Namespace) -> None:
    """Write the execution report and print what it says."""
    if execution_json is None:
        return
    from common.execution import ExecutionReport

    report = ExecutionReport.model_validate_json(execution_json)
    path = args.execution or args.out.with_name("execution.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(execution_json)
    print(
        f"executed {len(report.steps)} viewpoints ({report.settings.order} order): "
        f"cycle time {report.cycle_time_paper_s:.1f} s in the plan's order, "
        f"{report.cycle_time_tsp_s:.1f} s in the shortest tour; "
        f"the images show {100 * report.executed_coverage:.2f} % of the part in focus and "
        f"{100 * report.planned_captured:.2f} % of what the plan covers "
        f"(plan: {100 * report.planned_coverage:.2f} %)"
    )
    if report.unreachable:
        share = sum(u.surface_share for u in report.unreachable)
        print(
            f"{len(report.unreachable)} viewpoints not taken ({100 * share:.2f} % of the "
            "surface), each with its reason in the report; the first:"
        )
    for u in report.unreachable[:5]:
        print(f"  viewpoint {u.viewpoint_id} ({100 * u.surface_share:.2f} %): {u.reason}")
    if report.blocked_moves:
        print(
            f"warning: {len(report.blocked_moves)} straight joint moves between stops collide "
            "in the check and were driven anyway (--path-check refuse leaves their stops out; "
            "a real cell needs a motion planner for them), e.g. "
            + ", ".join(f"step {m.step}: {m.pair}" for m in report.blocked_moves[:3])
        )
    print(f"execution report: {path}")


def _submit(args: argparse.Namespace) -> int:
    if args.wait:
        result = _submit_and_wait(args, _bus(args), key=args.idempotency_key)
        write_plan(result.plan_json, args.out)
        _write_execution(result.execution_json, args)
        return 0
    from common.camera import load_camera
    from core.parts import part_source
    from vantage.cli import plan_settings
    from vantage.client import Client

    with open_bus(_bus(args)) as bus:
        reply = Client(bus).submit(
            part_source(args.part, args.units),
            load_camera(args.camera),
            plan_settings(args),
            repair=args.repair,  # type: ignore[arg-type]
            idempotency_key=args.idempotency_key,
            execute=_execute_settings(args),
        )
    print(reply.job_id + (" (existing job for this idempotency key)" if reply.duplicate else ""))
    return 0


def _submit_and_wait(
    args: argparse.Namespace,
    bus_config: BusConfig,
    key: str | None,
    audit_dir: Path | None = None,
) -> ResultReply:
    from common.audit import AuditRecorder
    from common.camera import load_camera
    from core.parts import part_source
    from vantage.cli import plan_settings
    from vantage.client import Client

    source = part_source(args.part, args.units)
    camera = load_camera(args.camera)
    recorder = AuditRecorder(audit_dir, "client") if audit_dir else None
    with contextlib.ExitStack() as stack:
        if recorder is not None:
            stack.callback(recorder.close)
        bus = stack.enter_context(open_bus(bus_config, recorder))
        client = Client(bus)
        job = client.submit(
            source,
            camera,
            plan_settings(args),
            repair=args.repair,
            idempotency_key=key,
            execute=_execute_settings(args),
        ).job_id
        print(f"job {job}", file=sys.stderr)
        with _event_progress(source.name, enabled=not args.quiet) as on_event:
            client.wait(job, on_event=on_event)
        return client.results(job)


@contextlib.contextmanager
def _event_progress(label: str, *, enabled: bool) -> Iterator[object]:
    """A rich progress display driven by job events: one bar per stage, by shard."""
    if not enabled:
        yield lambda event: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(
        TextColumn(f"[bold]{label}[/] {{task.description:>8}}"),
        BarColumn(),
        MofNCompleteColumn(),
        console=Console(stderr=True),
    ) as bar:
        tasks: dict[str, int] = {}

        def on_event(event: Event) -> None:
            if event.stage is None or event.total is None:
                return
            # the bridge counts captured viewpoints within its one execute task
            label = "capture" if event.kind == "progress" else event.stage
            if label not in tasks:
                tasks[label] = bar.add_task(label, total=event.total)
            bar.update(tasks[label], completed=event.done or 0, total=event.total)

        yield on_event


def write_plan(
    plan_json: str,
    out: Path,
    *,
    plot: Path | None = None,
    scene: Path | None = None,
    part: str | None = None,
    units: str | None = None,
    job_id: str | None = None,
    captures: Sequence[Any] = (),
) -> None:
    """Write a plan file and print its metrics; with ``plot`` its picture, with ``scene`` its
    Foxglove scene (MCAP), with the ``captures`` (`core.scene.SceneCapture`) of its
    execution if any."""
    plan = Plan.model_validate_json(plan_json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(plan_json)
    if (plot is not None or scene is not None) and part is not None:
        run, mesh = rebuild_run(plan, part, units)
        if plot is not None:
            from vantage.plot import render_plan

            render_plan(run, mesh, plot)
        if scene is not None:
            from core.scene import export_scene

            export_scene(run, mesh, scene, job_id=job_id, captures=captures)
    print(summary_line(plan))
    print(f"wrote {out}" + "".join(f" and {p}" for p in (plot, scene) if p))


def summary_line(plan: Plan, seconds: float | None = None) -> str:
    """The line a person reads after planning: viewpoints, verified coverage, and the method's
    own figures (CV and PE for the paper's, candidates and blind area for the cover method)."""
    m = plan.metrics
    if plan.settings.method == "cover":
        text = (
            f"{plan.part.name}: {m.viewpoints} viewpoints ({plan.settings.footprint}) from "
            f"{m.candidates} candidates, verified coverage {m.coverage:.2%} "
            f"({m.uncovered_mm2:.1f} mm² uncovered: {m.blind_mm2:.1f} mm² blind, "
            f"{m.unplanned_mm2:.1f} mm² left out)"
        )
    else:
        text = (
            f"{plan.part.name}: {m.viewpoints} viewpoints, {m.planar_patches} planar patches, "
            f"verified coverage {m.coverage:.2%} ({m.uncovered_mm2:.1f} mm² uncovered), "
            f"CV {m.constraint_violation:.4f}, PE {m.packing_efficiency:.3f}"
        )
    return text if seconds is None else f"{text}, planned in {seconds:.2f} s"


def rebuild_run(plan: Plan, part: str, units: str | None) -> tuple[Any, Any]:
    """A plan made elsewhere with the arrays its pictures need: the planning sample (re-drawn
    with the plan's seed), each point's viewpoint and the verified coverage of its poses."""
    import math

    from common.coverage import imaged_pairs
    from common.raycast import RayCaster
    from core.parts import load_source, part_source
    from core.pipeline import PlanRun, cover_sample_stage, sample_stage, verify_plan

    # a part planned with --repair has the repairs noted in the plan: reload it the same way
    mesh = load_source(part_source(part, units), repair=bool(plan.part.repairs))
    if plan.settings.method == "cover":
        sample = cover_sample_stage(mesh, plan.camera, plan.settings)
    else:
        sample = sample_stage(mesh, plan.camera, plan.settings)
    positions = np.array([v.position for v in plan.viewpoints])
    directions = np.array([v.direction for v in plan.viewpoints])
    ups = np.array([v.up for v in plan.viewpoints])
    footprint = plan.settings.footprint
    caster = RayCaster.for_mesh(mesh)
    max_inc = math.radians(plan.settings.max_incidence_deg)
    coverage = verify_plan(plan, mesh, caster)
    views, points = imaged_pairs(
        positions,
        directions,
        sample.points,
        sample.normals,
        plan.camera,
        caster,
        max_incidence_rad=max_inc,
        footprint=footprint,
        ups=ups,
    )
    view_of_point = np.zeros(len(sample), dtype=np.int64)
    view_of_point[points[::-1]] = views[::-1]  # the first viewpoint that images each point
    run = PlanRun(plan, {}, sample, np.zeros(len(sample), np.int64), view_of_point, coverage)
    return run, mesh


def _status(args: argparse.Namespace) -> int:
    from vantage.client import Client

    with open_bus(_bus(args)) as bus:
        status = Client(bus).status(args.job_id)
    print(status.model_dump_json(indent=2))
    return 0 if status.state != "failed" else 1


def _result(args: argparse.Namespace) -> int:
    from vantage.client import Client

    with open_bus(_bus(args)) as bus:
        result = Client(bus).results(args.job_id)
    write_plan(result.plan_json, args.out)
    args.execution = None
    _write_execution(result.execution_json, args)
    return 0


def _cancel(args: argparse.Namespace) -> int:
    from vantage.client import Client

    with open_bus(_bus(args)) as bus:
        Client(bus).cancel(args.job_id)
    print(f"cancelled {args.job_id}")
    return 0


def _dead_letters(args: argparse.Namespace) -> int:
    from vantage.client import Client

    with open_bus(_bus(args)) as bus:
        client = Client(bus)
        if args.redrive:
            client.redrive(args.redrive)
            print(f"redriven {args.redrive}")
            return 0
        dead = client.dead_letters().dead
    print(json.dumps([d.model_dump() for d in dead], indent=2))
    return 0


def _audit(args: argparse.Namespace) -> int:
    """``vantage audit timeline``: a job's story across every service's audit file."""
    from vantage.replay import load_records, timeline, to_json

    if args.audit_command == "export-scene":
        plan = Plan.model_validate_json(args.plan.read_text())
        from core.scene import export_scene

        run, mesh = rebuild_run(plan, args.part, args.units)
        export_scene(run, mesh, args.out, job_id=args.job)
        print(f"wrote {args.out}: open it in Foxglove (3D panel: /part, /segments, /frusta)")
        return 0
    if args.audit_command == "recover":
        from common.audit import recover

        out = args.out or args.file.with_suffix(".recovered.mcap")
        count = recover(args.file, out)
        print(f"wrote {out}: {count} messages recovered")
        return 0
    try:
        records = load_records(args.files)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    if args.job is None:
        jobs = sorted(
            {
                r.payload["job_id"]
                for r in records
                if r.topic == "vantage.submit.reply" and "job_id" in r.payload
            }
        )
        print("\n".join(jobs) if jobs else "no jobs in these files")
        return 0
    try:
        rows = timeline(records, args.job)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    if args.json:
        print(to_json(rows))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"job {args.job}: {len(rows)} events")
    for col in ("t (s)", "service", "event", "stage", "shard", "worker", "detail"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            f"{r.time_s:.3f}",
            r.service,
            r.what,
            r.stage or "",
            "" if r.shard is None else str(r.shard),
            r.worker or "",
            r.detail,
        )
    console = Console()
    (console if console.is_terminal else Console(width=160)).print(table)
    return 0


def _replay(args: argparse.Namespace) -> int:
    """``vantage replay --verify``: re-run a recorded job; exit 1 when a result differs."""
    from vantage.replay import load_records, republish, verify

    if args.republish:
        try:
            records = load_records(args.files)
        except ValueError as exc:
            raise CommandError(str(exc)) from exc
        with open_bus(_bus(args)) as bus:
            for line in republish(
                records, bus, rate=args.rate, job_id=args.job, events=args.events
            ):
                print(line)
        return 0
    if args.job is None:
        raise CommandError("replay --verify needs --job JOB (vantage audit timeline lists them)")
    try:
        records = load_records(args.files)
        result, _ = verify(records, args.job)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    for line in result.differences:
        print(f"DIFFERS  {line}")
    print(
        f"job {args.job}: {len(result.checked)} recorded results re-run, "
        f"{len(result.differences)} differences: " + ("VERIFIED" if result.ok else "FAILED")
    )
    return 0 if result.ok else 1


def _reach(args: argparse.Namespace) -> int:
    """``vantage reach``: reachability of a plan's viewpoints in a UR5e cell, and cycle times."""
    from core.robot.cell import DEFAULT_FIXTURE_M, HOME_Q, Cell, reachability
    from core.robot.collision import CollisionScene
    from core.robot.ordering import tsp_order

    plan = Plan.model_validate_json(args.plan.read_text())
    fixture = np.eye(4)
    if args.fixture_mm is None:
        fixture[:3, 3] = DEFAULT_FIXTURE_M
    else:
        fixture[:3, 3] = np.asarray(args.fixture_mm) * 1e-3  # mm at the edge, metres inside
    cell = Cell.with_turntable(args.turntable, fixture=fixture)
    mesh = None
    if args.flip or not args.no_collision:
        from core.parts import load_source, part_source

        part = args.part or plan.part.name
        mesh = load_source(part_source(part, args.units), repair=bool(plan.part.repairs))
    if args.flip:
        assert mesh is not None
        cell = cell.with_flip(float(mesh.bounds[1, 2]))  # rests on the top of its mesh's box
    scene = None if args.no_collision else CollisionScene.for_cell(cell, mesh)
    reach = reachability(cell, plan, collisions=scene)
    ok = reach.reachable
    rank = np.argsort(np.argsort(reach.order[ok]))
    order = tsp_order(
        reach.q[ok],
        reach.angle_rad[ok],
        rank,
        HOME_Q,
        setup=reach.setup_index[ok],
        setup_change_s=args.setup_change_s,
    )
    share = dict(zip(reach.viewpoint_ids.tolist(), reach.surface_share.tolist(), strict=True))
    area = plan.part.area_mm2
    names = [u.name for u in cell.setups]
    result = {
        "viewpoints": len(plan.viewpoints),
        "reachable": int(reach.n_reachable),
        "setups": [
            {
                "name": name,
                "seat": np.round(u.seat, 6).tolist(),
                "viewpoints": int((reach.setup_index == s).sum()),
                "surface_share": round(float(reach.surface_share[reach.setup_index == s].sum()), 5),
            }
            for s, (name, u) in enumerate(zip(names, cell.setups, strict=True))
        ],
        "reached": [
            {"viewpoint": int(v), "setup": names[s], "turntable_stop": int(a)}
            for v, s, a in zip(
                reach.viewpoint_ids[ok], reach.setup_index[ok], reach.angle_index[ok], strict=True
            )
        ],
        "unreachable": [
            {
                "viewpoint": int(v),
                "reason": r,
                "surface_share": round(share[v], 5),
                "area_mm2": round(share[v] * area, 2),
            }
            for v, r in reach.unreachable
        ],
        "unreachable_surface_share": round(reach.unreachable_share, 5),
        "turntable_stops_used": sorted({int(a) for a in reach.angle_index[ok]}),
        "cycle_time_s": round(float(order.paper.total_s), 3),
        "moves_s": round(float(order.paper.moves_s), 3),
        "turntable_s": round(float(order.paper.turntable_s), 3),
        "setup_changes": order.paper.setup_changes,
        "setup_change_s": round(float(order.paper.setup_change_s), 3),
        "tsp_cycle_time_s": round(float(order.tsp.total_s), 3),
        "tsp_turntable_s": round(float(order.tsp.turntable_s), 3),
        "tsp_visit": [int(reach.viewpoint_ids[ok][i]) for i in order.visit],
        "collisions_checked": reach.collisions_checked,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        checked = "collisions checked" if scene else "collisions NOT checked"
        print(
            f"{result['reachable']}/{result['viewpoints']} viewpoints reachable "
            f"(turntable stops used: {result['turntable_stops_used']}; {checked}); "
            f"{100 * reach.unreachable_share:.1f} % of the surface unreachable"
        )
        if len(names) > 1:
            for item in result["setups"]:
                print(
                    f"  setup {item['name']}: {item['viewpoints']} viewpoints "
                    f"({100 * item['surface_share']:.1f} % of the surface)"
                )
        changes = (
            f", {result['setup_changes']} setup change(s) {result['setup_change_s']:.0f} s"
            if result["setup_changes"]
            else ""
        )
        print(
            f"cycle time, paper order {result['cycle_time_s']:.1f} s (moves "
            f"{result['moves_s']:.1f} s, turntable {result['turntable_s']:.1f} s{changes}); "
            f"TSP order {result['tsp_cycle_time_s']:.1f} s (turntable "
            f"{result['tsp_turntable_s']:.1f} s)"
        )
        for item in result["unreachable"]:
            print(
                f"  viewpoint {item['viewpoint']} ({100 * item['surface_share']:.2f} % of the "
                f"surface, {item['area_mm2']:.0f} mm²): {item['reason']}"
            )
    return 0
