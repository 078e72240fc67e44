"""Writing a plan made elsewhere (on a cluster, in a recording): the plan file, its metrics line,
and on request its picture and Foxglove scene."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common.models import Plan
from vantage.commands.errors import read_model
from vantage.commands.rebuild import rebuild_run

__all__ = ["read_plan", "summary_line", "write_plan"]

#: What to give a command that reads a plan.
_PLAN_FIX = "give the plan JSON that `vantage plan` or `vantage run` wrote (--out)"


def read_plan(path: Path) -> Plan:
    """The plan file ``path``; a missing, unreadable or other file is a usage `CommandError`
    that names it and its first problem."""
    return read_model(path, Plan, noun="plan file", kind="a Vantage plan", fix=_PLAN_FIX)


def write_plan(
    plan_json: str,
    out: Path,
    *,
    plot: Path | None = None,
    scene: Path | None = None,
    part: str | None = None,
    units: str | None = None,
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

            export_scene(run, mesh, scene, captures=captures)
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
