"""From a plan to the cell's program: reach every viewpoint, order the stops, light each one.

The plan's viewpoints are in the part frame. :func:`~core.robot.reach.reachability`
finds each one's turntable angle and joint vector; those the cell cannot take are listed with
their reason and the share of the surface they were responsible for, never dropped silently.
The reachable ones are visited in the plan's order (the paper's bottom-to-top regions) or in
the joint-space tour that takes least time; both cycle times are reported.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from common.execution import BlockedMove, ExecuteSettings, UnreachableView
from common.models import Plan, Viewpoint
from common.types import FloatArray
from core.robot.cell import HOME_Q, Cell, camera_pose
from core.robot.collision import CollisionScene
from core.robot.ordering import tsp_order
from core.robot.reach import Reach, reachability
from core.robot.routing import check_moves

if TYPE_CHECKING:
    from common.mesh import InspectionMesh

__all__ = ["CellProgram", "Program", "ProgramStep", "build_program"]

#: LED levels for one viewpoint.
Lighting = Callable[[Viewpoint], NDArray[np.uint8]]


@dataclass(frozen=True, eq=False)
class ProgramStep:
    """One stop of the cell: where the turntable and arm go, how it is lit, what it images.

    Attributes
    ----------
    step : int
        Position in the program, 0 first; with the job id, the step's identity.
    viewpoint_id : int
    q : (6,) float, rad
        Arm joints.
    turntable_rad : float
    setup : int
        Index of the part's placement (``Cell.setups``): 0 upright, 1 turned over.
    setup_name : str
    camera_in_part : (4, 4) float
        Part → camera optical frame at this stop (metres).
    levels : (n,) uint8
        LED ring levels.
    """

    step: int
    viewpoint_id: int
    q: FloatArray
    turntable_rad: float
    setup: int
    setup_name: str
    camera_in_part: FloatArray
    levels: NDArray[np.uint8]


@dataclass(frozen=True, eq=False)
class Program:
    """The steps of a plan's execution, in order, and where the arm parks for a setup change."""

    steps: tuple[ProgramStep, ...]
    home_q: FloatArray


@dataclass(frozen=True, eq=False)
class CellProgram:
    """A program and what it leaves out, with the cycle time of each visiting order."""

    program: Program
    unreachable: tuple[UnreachableView, ...]
    cycle_time_paper_s: float
    cycle_time_tsp_s: float
    #: Moves between stops that collide (``path_check="report"``), in program order.
    blocked_moves: tuple[BlockedMove, ...] = ()

    def to_json(self) -> str:
        """The program as JSON, exactly (floats round-trip), for the journal."""
        return json.dumps(
            {
                "home_q": self.program.home_q.tolist(),
                "steps": [
                    {
                        "step": s.step,
                        "viewpoint_id": s.viewpoint_id,
                        "q": s.q.tolist(),
                        "turntable_rad": s.turntable_rad,
                        "setup": s.setup,
                        "setup_name": s.setup_name,
                        "camera_in_part": s.camera_in_part.tolist(),
                        "levels": s.levels.astype(np.uint8).tobytes().hex(),
                    }
                    for s in self.program.steps
                ],
                "unreachable": [u.model_dump() for u in self.unreachable],
                "cycle_time_paper_s": self.cycle_time_paper_s,
                "cycle_time_tsp_s": self.cycle_time_tsp_s,
                "blocked_moves": [m.model_dump() for m in self.blocked_moves],
            }
        )

    @classmethod
    def from_json(cls, text: str) -> CellProgram:
        raw = json.loads(text)
        steps = tuple(
            ProgramStep(
                step=s["step"],
                viewpoint_id=s["viewpoint_id"],
                q=np.array(s["q"]),
                turntable_rad=s["turntable_rad"],
                setup=s["setup"],
                setup_name=s["setup_name"],
                camera_in_part=np.array(s["camera_in_part"]),
                levels=np.frombuffer(bytes.fromhex(s["levels"]), dtype=np.uint8).copy(),
            )
            for s in raw["steps"]
        )
        return cls(
            Program(steps, np.array(raw["home_q"])),
            tuple(UnreachableView.model_validate(u) for u in raw["unreachable"]),
            raw["cycle_time_paper_s"],
            raw["cycle_time_tsp_s"],
            tuple(BlockedMove.model_validate(m) for m in raw["blocked_moves"]),
        )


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
            at every viewpoint and along every move between stops (straight joint moves,
            densely sampled); ``settings.path_check`` says whether a colliding move is
            reported or its stop left out. None checks nothing.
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
    visit = [int(rows[r]) for r in (order.visit if settings.order == "tsp" else order.paper.visit)]
    blocked = _blocked_moves(scene, reach, visit)
    refused: list[UnreachableView] = []
    while settings.path_check == "refuse" and blocked:  # leave them out, check the rest again
        refused += [
            UnreachableView(
                viewpoint_id=int(reach.viewpoint_ids[i]),
                reason=f"collision on the move there: {pair}",
                surface_share=float(reach.surface_share[i]),
            )
            for i, pair in blocked.items()
        ]
        visit = [i for i in visit if i not in blocked]
        blocked = _blocked_moves(scene, reach, visit)
    steps = []
    for k, i in enumerate(visit):
        vp = plan.viewpoints[i]
        setup_i = int(reach.setup_index[i])
        steps.append(
            ProgramStep(
                step=k,
                viewpoint_id=vp.id,
                q=reach.q[i],
                turntable_rad=float(reach.angle_rad[i]),
                setup=setup_i,
                setup_name=cell.setups[setup_i].name,
                camera_in_part=camera_pose(vp.position, vp.direction, vp.up),
                levels=lighting(vp),
            )
        )
    moves = tuple(
        BlockedMove(step=k, viewpoint_id=int(reach.viewpoint_ids[i]), pair=blocked[i])
        for k, i in enumerate(visit)
        if i in blocked
    )
    return CellProgram(
        Program(tuple(steps), np.array(HOME_Q)),
        unreachable + tuple(refused),
        order.paper.total_s,
        order.tsp.total_s,
        moves,
    )


def _blocked_moves(scene: CollisionScene | None, reach: Reach, visit: list[int]) -> dict[int, str]:
    """The stops whose straight joint move from the previous stop (from home after a setup
    change or a turntable turn) collides, with the first colliding pair; all moves in one
    batch per group."""
    if scene is None or not visit:
        return {}
    home = np.array(HOME_Q)
    setup = reach.setup_index[visit]
    angle = reach.angle_rad[visit]
    # from home after a setup change or a turn of the table (the arm parks for both)
    starts = np.array(
        [
            reach.q[visit[k - 1]]
            if k and setup[k - 1] == setup[k] and angle[k - 1] == angle[k]
            else home
            for k in range(len(visit))
        ]
    )
    blocked: dict[int, str] = {}
    for a, s in sorted({(float(a), int(s)) for a, s in zip(angle, setup, strict=True)}):
        mine = np.flatnonzero((angle == a) & (setup == s))
        moves = check_moves(scene, starts[mine], reach.q[visit][mine], a, setup_index=s)
        blocked.update({visit[mine[k]]: str(moves.pair[k]) for k in np.flatnonzero(~moves.clear)})
    return blocked
