"""The viewpoint worker: runs the finish task (regions, order, verified coverage, the plan).

With an audit directory, it also writes each finished job's Foxglove scene there, live:
``scene-<job>.mcap`` beside the MCAP audit trail.
"""

from __future__ import annotations

from collections.abc import Callable

from common.wire import TaskLease
from common.worker import TaskResult, WorkerConfig, run_worker
from core.stages import served_by

__all__ = ["STAGES", "main"]

STAGES = served_by("viewpoint")


def main(config: WorkerConfig) -> int:
    """Serve viewpoint tasks until SIGTERM."""
    from core.pipeline import PlanRun
    from core.scene import export_scene
    from core.tasks import run_task

    def compute(task: TaskLease, fetch: Callable[[str], bytes]) -> TaskResult:
        result = run_task(task.stage, task.shard, task.blobs, fetch)
        if config.audit_dir is not None and result.detail is not None:
            finished, sample, patch_labels, mesh = result.detail
            run = PlanRun(
                finished.plan,
                {},
                sample,
                patch_labels,
                finished.view_of_point,
                finished.coverage,
            )
            export_scene(
                run, mesh, config.audit_dir / f"scene-{task.job_id}.mcap", job_id=task.job_id
            )
        return result

    return run_worker(config, compute)
