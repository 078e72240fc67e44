"""``vantage export urscript``: an executed plan as a UR5e program (`core.robot.urscript`).

It reads the execution report a job with ``--execute`` wrote and writes the URScript program
that drives the same moves, with hooks for the setup changes, the turntable and the captures;
optionally the joint targets and the camera poses (robot base frame) as CSV.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import TYPE_CHECKING

from vantage.commands.errors import CommandError

if TYPE_CHECKING:
    from common.execution import ExecutionReport

    _Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

__all__ = ["add_export_parser", "export"]

_REPORT_FIX = "pass the execution.json that `vantage run|submit --execute` wrote"


def add_export_parser(sub: _Subparsers) -> None:
    """``vantage export urscript EXECUTION.json [--out F] [--csv F] [--poses F] [--plan F]``."""
    from core.robot.motion import A_MAX, V_MAX

    parser = sub.add_parser("export", help="write an executed plan as a program for a real robot")
    formats = parser.add_subparsers(dest="export_format", required=True)
    script = formats.add_parser(
        "urscript", help="a URScript program for the UR5e, with hooks for setup, table, camera"
    )
    script.add_argument(
        "execution", metavar="EXECUTION.json", type=Path, help="the job's execution report"
    )
    script.add_argument(
        "--out",
        type=Path,
        help="URScript program to write (default: program.script beside EXECUTION.json)",
    )
    script.add_argument(
        "--csv", type=Path, help="CSV of the joint targets (rad) to write (default: none)"
    )
    script.add_argument(
        "--poses",
        type=Path,
        help="CSV of the camera poses in the robot base frame to write: position (m) and "
        "rotation vector (rad), by forward kinematics of the targets (default: none)",
    )
    script.add_argument(
        "--plan",
        type=Path,
        help="the job's plan, to name the part in the header; it must be the plan executed "
        "(default: plan.json beside EXECUTION.json, if it is that plan)",
    )
    script.add_argument(
        "--speed",
        type=float,
        default=V_MAX,
        help=f"joint speed of every movej (rad/s), at most π (default: {V_MAX:.4f}, as executed)",
    )
    script.add_argument(
        "--acceleration",
        type=float,
        default=A_MAX,
        help=f"joint acceleration of every movej (rad/s²) (default: {A_MAX}, as executed)",
    )


def export(args: argparse.Namespace) -> int:
    """``vantage export urscript``: write the program (and CSVs); say what it holds."""
    from core.robot.urscript import (
        URScriptError,
        camera_poses_csv,
        joint_targets_csv,
        read_urscript,
        urscript,
    )

    report = _read_report(args.execution)
    part = _part_name(args.execution, args.plan, report.plan_sha256)
    try:
        text = urscript(
            report, part=part, joint_speed=args.speed, joint_acceleration=args.acceleration
        )
    except URScriptError as exc:
        raise CommandError(
            f"cannot write {args.execution} as URScript: {exc}", usage=True
        ) from None
    out = args.out or args.execution.with_name("program.script")
    written = [_write(out, text)]
    if args.csv is not None:
        written.append(_write(args.csv, joint_targets_csv(report)))
    if args.poses is not None:
        written.append(_write(args.poses, camera_poses_csv(report)))
    kinds = [s.kind for s in read_urscript(text)]
    print(
        f"wrote {', '.join(map(str, written))}: {kinds.count('movej')} moves "
        f"({kinds.count('movej') - kinds.count('capture')} of them home), "
        f"{kinds.count('capture')} captures, {kinds.count('setup')} setup changes and "
        f"{kinds.count('turntable')} turntable moves (the first of each sets up the cell); "
        "adapt the hooks at the top of the script to the cell"
    )
    if report.blocked_moves:
        print(
            f"warning: {len(report.blocked_moves)} moves collide in Vantage's check (marked "
            "WARNING in the script): give them a detour before running it on a robot"
        )
    return 0


def _read_report(path: Path) -> ExecutionReport:
    """The execution report ``path``; a missing or other file is a usage `CommandError`."""
    from common.execution import ExecutionReport
    from vantage.commands.errors import read_model

    return read_model(
        path, ExecutionReport, noun="execution report", kind="an execution report", fix=_REPORT_FIX
    )


def _part_name(execution: Path, plan: Path | None, plan_sha256: str) -> str | None:
    """The part's name from the executed plan: ``plan``, or plan.json beside the report if it
    is the plan executed; None without one."""
    from vantage.commands.plan_output import read_plan

    path = plan or execution.with_name("plan.json")
    if plan is None and not path.is_file():
        return None
    if hashlib.sha256(path.read_bytes()).hexdigest() != plan_sha256:
        if plan is None:
            return None
        raise CommandError(
            f"{plan} is not the plan {execution} executed (its sha256 differs): pass that "
            "job's plan, or leave --plan out",
            usage=True,
        )
    return read_plan(path).part.name


def _write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path``, making its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
