"""The segmenter worker: runs the sample, planar and fov (per-patch shard) tasks of jobs, and
the cover method's per-region shards."""

from __future__ import annotations

from collections.abc import Callable

from common.wire import TaskLease
from common.worker import TaskResult, WorkerConfig, run_worker
from core.stages import served_by

__all__ = ["STAGES", "compute", "main"]

STAGES = served_by("segmenter")


def compute(task: TaskLease, fetch: Callable[[str], bytes]) -> TaskResult:
    """One segmentation task (run in the worker's task process)."""
    from core.tasks import run_task

    return run_task(task.stage, task.shard, task.blobs, fetch)


def main(config: WorkerConfig) -> int:
    """Serve segmentation tasks until SIGTERM; any number of segmenters may run at once.
    Tasks run in a child process, so a cancel stops one at once."""
    return run_worker(config, compute, isolated=True)
