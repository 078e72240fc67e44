"""From a plan to the cell's program: reach every viewpoint, order the stops, light each one.

The plan's viewpoints are in the part frame. :func:`~services.robot_bridge.cell.reachability`
finds each one's turntable angle and joint vector; those the cell cannot take are listed with
their reason and the share of the surface they were responsible for, never dropped silently.
The reachable ones are visited in the plan's order (the paper's bottom-to-top regions) or in
the joint-space tour that takes least time; both cycle times are reported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from common.execution import ExecuteSettings, UnreachableView
from common.models import Plan, Viewpoint
from services.robot_bridge.cell import HOME_Q, Cell, camera_pose, reachability
from services.robot_bridge.collision import CollisionScene
from services.robot_bridge.execution import Program, ProgramStep
from services.robot_bridge.ordering import tsp_order

if TYPE_CHECKING:
    from common.mesh import InspectionMesh

__all__ = ["CellProgram", "build_program"]

#: LED levels for one viewpoint.
Lighting = Callable[[Viewpoint], NDArray[np.uint8]]


@dataclass(frozen=True, eq=False)
class CellProgram:
    """A program and what it leaves out, with the cycle time of each visiting order."""

    program: Program
    unreachable: tuple[UnreachableView, ...]
    cycle_time_paper_s: float
    cycle_time_tsp_s: float


def build_program(
    plan: Plan,
    cell: Cell,
    settings: ExecuteSettings,
    *,
    lighting: Lighting,
    part: InspectionMesh | None = None,
) -> CellProgram:
    """The steps that execute ``plan`` on ``cell``, in the order ``settings.order`` asks for.

    Args:
        plan: viewpoints in the part frame.
        cell: robot, fixture, turntable stops.
        settings: visiting order (``cell`` already has the turntable stops).
        lighting: LED levels of each viewpoint.
        part: the part's mesh, to check arm and camera against it, the fixture and the table
            at every viewpoint; None checks nothing.
    """
    scene = CollisionScene.for_cell(cell, part) if part is not None else None
    reach = reachability(cell, plan, q_start=HOME_Q, collisions=scene)
    unreachable = tuple(
        UnreachableView(
            viewpoint_id=int(vid),
            reason=reason,
            surface_share=float(reach.surface_share[reach.viewpoint_ids == vid][0]),
        )
        for vid, reason in reach.unreachable
    )
    rows = np.flatnonzero(reach.reachable)
    rank = np.argsort(np.argsort(reach.order[rows], kind="stable"), kind="stable")
    setup = reach.setup_index[rows]
    order = tsp_order(reach.q[rows], reach.angle_rad[rows], rank, HOME_Q, setup=setup)
    visit = order.visit if settings.order == "tsp" else order.paper.visit
    steps = []
    for k, r in enumerate(visit):
        i = int(rows[r])
        vp = plan.viewpoints[i]
        steps.append(
            ProgramStep(
                step=k,
                viewpoint_id=vp.id,
                q=reach.q[i],
                turntable_rad=float(reach.angle_rad[i]),
                setup=int(reach.setup_index[i]),
                setup_name=cell.setups[int(reach.setup_index[i])].name,
                camera_in_part=camera_pose(vp.position, vp.direction, vp.up),
                levels=lighting(vp),
            )
        )
    return CellProgram(
        Program(tuple(steps), np.array(HOME_Q)),
        unreachable,
        order.paper.total_s,
        order.tsp.total_s,
    )
