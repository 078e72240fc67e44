"""The segmenter worker: runs the sample, planar and fov (per-patch shard) tasks of jobs."""

from __future__ import annotations

from common.worker import WorkerConfig, run_worker

__all__ = ["STAGES", "main"]

STAGES = ("sample", "planar", "fov")


def main(config: WorkerConfig) -> int:
    """Serve segmentation tasks until SIGTERM; any number of segmenters may run at once."""
    from vantage.tasks import run_task

    return run_worker(config, run_task)
