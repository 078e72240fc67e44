"""A plan made elsewhere rebuilt into the `PlanRun` its picture and scene are drawn from."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from common.models import Plan

if TYPE_CHECKING:
    from common.mesh import InspectionMesh
    from core.pipeline import PlanRun

__all__ = ["rebuild_run"]


def rebuild_run(plan: Plan, part: str, units: str | None) -> tuple[PlanRun, InspectionMesh]:
    """A plan made elsewhere with the arrays its pictures need: the planning sample (re-drawn
    with the plan's seed), each point's viewpoint and the verified coverage of its poses."""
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
