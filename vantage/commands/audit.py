"""The audit and replay commands: a job's story across the services' MCAP files, a plan's
Foxglove scene, recovery of an unfinished file, and re-running or republishing a recording."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from common.bus import open_bus
from vantage.commands.errors import CommandError
from vantage.commands.rebuild import rebuild_run
from vantage.options import bus_config

if TYPE_CHECKING:
    from common.audit import AuditRecord

__all__ = ["audit", "replay"]


def audit(args: argparse.Namespace) -> int:
    """``vantage audit``: its ``timeline``, ``export-scene`` or ``recover`` subcommand."""
    if args.audit_command == "export-scene":
        return _export_scene(args)
    if args.audit_command == "recover":
        return _recover(args)
    return _timeline(args)


def _export_scene(args: argparse.Namespace) -> int:
    """``vantage audit export-scene``: a plan's Foxglove scene."""
    from core.scene import export_scene
    from vantage.commands.plan_output import read_plan

    plan = read_plan(args.plan)
    run, mesh = rebuild_run(plan, args.part, args.units)
    export_scene(run, mesh, args.out, job_id=args.job)
    print(f"wrote {args.out}: open it in Foxglove (3D panel: /part, /segments, /frusta)")
    return 0


def _recover(args: argparse.Namespace) -> int:
    """``vantage audit recover``: rewrite an unfinished MCAP file as a valid one."""
    from common.audit import recover

    out = args.out or args.file.with_suffix(".recovered.mcap")
    count = recover(args.file, out)
    print(f"wrote {out}: {count} messages recovered")
    return 0


def _timeline(args: argparse.Namespace) -> int:
    """``vantage audit timeline``: the jobs the files hold, or one job's story."""
    from vantage.commands.timeline import timeline

    return timeline(args, _load(args.files))


def replay(args: argparse.Namespace) -> int:
    """``vantage replay``: republish a recording onto the bus, or re-run a recorded job and
    check it (exit 1 when a result differs)."""
    if args.republish:
        return _republish(args)
    from vantage.progress import task_progress
    from vantage.replay import verify

    if args.job is None:
        raise CommandError(
            "replay --verify needs --job JOB (vantage audit timeline lists them)", usage=True
        )
    with task_progress("replay") as show:
        show("reading the audit files")
        records = _load(args.files)

        def step(task: str, done: int, total: int) -> None:
            stage, _, shard = task.partition(":")
            what = f"re-running {stage}, shard {shard}" if shard else "comparing the plan file"
            show(what, done, total)

        try:
            result, _ = verify(records, args.job, progress=step)
        except ValueError as exc:
            raise CommandError(str(exc)) from exc
    rejected = sum(r.rejected for r in records)
    if rejected:
        print(f"skipped {rejected} rejected messages (vantage audit timeline lists them)")
    for line in result.differences:
        print(f"DIFFERS  {line}")
    print(
        f"job {args.job}: {len(result.checked)} recorded results re-run, "
        f"{len(result.differences)} differences: " + ("VERIFIED" if result.ok else "FAILED")
    )
    return 0 if result.ok else 1


def _republish(args: argparse.Namespace) -> int:
    """``vantage replay --republish``: send the recorded requests again, with their timing."""
    from vantage.replay import republish

    records = _load(args.files)
    with open_bus(bus_config(args)) as bus:
        for line in republish(records, bus, rate=args.rate, job_id=args.job, events=args.events):
            print(line)
    return 0


def _load(files: list[Path]) -> list[AuditRecord]:
    """The audit records of ``files`` (MCAP files or folders)."""
    from vantage.replay import load_records

    for path in files:
        if not path.exists():
            raise CommandError(
                f"{path}: no such file or folder: give the folder --audit-dir wrote "
                "(e.g. out/audit) or its .mcap files",
                usage=True,
            )
    try:
        return load_records(files)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
