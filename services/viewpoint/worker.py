"""The viewpoint worker: runs the finish task (regions, order, verified coverage, the plan).

With an audit directory, it also writes each finished job's Foxglove scene there, live:
``scene-<job>.mcap`` beside the MCAP audit trail.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

from common.wire import TaskLease
from common.worker import TaskResult, WorkerConfig, run_worker
from core.stages import served_by

__all__ = ["STAGES", "compute", "main"]

STAGES = served_by("viewpoint")


def compute(
    task: TaskLease, fetch: Callable[[str], bytes], *, audit_dir: Path | None = None
) -> TaskResult:
    """One finish task (run in the worker's task process); with ``audit_dir``, the job's
    Foxglove scene is written there too."""
    from core.pipeline import PlanRun
    from core.scene import export_scene
    from core.tasks import run_task

    result = run_task(task.stage, task.shard, task.blobs, fetch)
    if audit_dir is not None and result.detail is not None:
        finished, sample, patch_labels, mesh = result.detail
        run = PlanRun(
            finished.plan, {}, sample, patch_labels, finished.view_of_point, finished.coverage
        )
        export_scene(run, mesh, audit_dir / f"scene-{task.job_id}.mcap", job_id=task.job_id)
    return result  # only its blobs and facts leave the task process


def main(config: WorkerConfig) -> int:
    """Serve viewpoint tasks until SIGTERM, in a child process so a cancel stops one at once."""
    return run_worker(config, partial(compute, audit_dir=config.audit_dir), isolated=True)
