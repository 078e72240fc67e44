"""``vantage reach``: which viewpoints of a plan a UR5e cell reaches without collisions, and the
cycle time in the plan's and the shortest (TSP) order."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

import numpy as np

from common.models import Plan

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from core.parts import PartSource
    from core.robot.cell import Cell
    from core.robot.reach import Reach
    from vantage.progress import TaskShow

__all__ = ["reach"]


def reach(args: argparse.Namespace) -> int:
    """``vantage reach``: reachability of a plan's viewpoints in a UR5e cell, and cycle times;
    a progress bar on stderr says what is under way."""
    from vantage.commands.plan_output import read_plan
    from vantage.progress import task_progress

    plan = read_plan(args.plan)  # a wrong file is said before any progress display
    with task_progress("reach") as show:
        cell, found = _reach(args, plan, show)
        show("ordering the reached viewpoints (shortest tour)")
        result = _report(plan, cell, found, setup_change_s=args.setup_change_s)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_report(result, found.unreachable_share, checked=found.collisions_checked)
    return 0


def _reach(args: argparse.Namespace, plan: Plan, show: TaskShow) -> tuple[Cell, Reach]:
    """The cell of the arguments and where it reaches the plan's viewpoints, telling ``show``
    what is under way: the part and collision scene, then the arm poses' collision checks."""
    from core.robot.collision import CollisionScene
    from core.robot.reach import reachability

    if args.flip or not args.no_collision:
        show(f"loading the part {args.part or plan.part.name}")
    cell, mesh = _cell(args, plan)
    scene = None
    if not args.no_collision:
        show("building the collision scene (arm, camera, part, fixture, table)")
        scene = CollisionScene.for_cell(cell, mesh)
    stops = len(cell.turntable_angles_rad)
    where = (
        f"{len(plan.viewpoints)} viewpoints, {len(cell.setups)} setup(s), "
        f"{stops} turntable stop{'s' if stops > 1 else ''}"
    )
    show(f"inverse kinematics ({where})")

    def checking(done: int, total: int) -> None:
        show(f"arm poses checked for collisions ({where})", done, total)

    return cell, reachability(cell, plan, collisions=scene, progress=checking)


def _cell(args: argparse.Namespace, plan: Plan) -> tuple[Cell, InspectionMesh | None]:
    """The cell of the arguments (turntable stops, fixture, flipped setup) and the plan's part,
    loaded when collisions are checked or the part is turned over."""
    from core.robot.cell import DEFAULT_FIXTURE_M, Cell

    fixture = np.eye(4)
    if args.fixture_mm is None:
        fixture[:3, 3] = DEFAULT_FIXTURE_M
    else:
        fixture[:3, 3] = np.asarray(args.fixture_mm) * 1e-3  # mm at the edge, metres inside
    cell = Cell.with_turntable(args.turntable, fixture=fixture)
    mesh = None
    if args.flip or not args.no_collision:
        from core.parts import load_source

        mesh = load_source(_part_source(args, plan), repair=bool(plan.part.repairs))
    if args.flip:
        assert mesh is not None
        cell = cell.with_flip(float(mesh.bounds[1, 2]))  # rests on the top of its mesh's box
    return cell, mesh


def _part_source(args: argparse.Namespace, plan: Plan) -> PartSource:
    """The part of ``--part``, else the plan's part by name; a plan of a mesh file needs
    ``--part`` (the plan keeps the file's name, not its path)."""
    from common.errors import MeshLoadError
    from core.parts import part_source
    from vantage.commands.errors import CommandError

    try:
        return part_source(args.part or plan.part.name, args.units)
    except MeshLoadError as exc:
        if args.part is not None or exc.problem != "missing":
            raise
        skip = "" if args.flip else ", or --no-collision"
        raise CommandError(
            f"the plan's part {plan.part.name!r} is not a bundled or generated part: pass "
            f"--part with its mesh file (and --units {plan.part.units}){skip}",
            usage=True,
        ) from None


def _report(plan: Plan, cell: Cell, reach: Reach, *, setup_change_s: float) -> dict[str, Any]:
    """What ``--json`` prints: reached and unreachable viewpoints per setup, and the cycle
    times of the plan's order and of the shortest tour through the reached ones."""
    from core.robot.cell import HOME_Q
    from core.robot.ordering import tsp_order

    ok = reach.reachable
    rank = np.argsort(np.argsort(reach.order[ok]))
    order = tsp_order(
        reach.q[ok],
        reach.angle_rad[ok],
        rank,
        HOME_Q,
        setup=reach.setup_index[ok],
        setup_change_s=setup_change_s,
    )
    share = dict(zip(reach.viewpoint_ids.tolist(), reach.surface_share.tolist(), strict=True))
    area = plan.part.area_mm2
    names = [u.name for u in cell.setups]
    return {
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


def _print_report(result: dict[str, Any], unreachable_share: float, *, checked: bool) -> None:
    """The report as a person reads it: reach, setups, cycle times, each unreachable view."""
    print(
        f"{result['reachable']}/{result['viewpoints']} viewpoints reachable "
        f"(turntable stops used: {result['turntable_stops_used']}; "
        f"{'collisions checked' if checked else 'collisions NOT checked'}); "
        f"{100 * unreachable_share:.1f} % of the surface unreachable"
    )
    if len(result["setups"]) > 1:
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
