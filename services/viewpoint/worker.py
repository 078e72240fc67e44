"""The viewpoint worker: runs the finish task (regions, order, verified coverage, the plan)."""

from __future__ import annotations

from common.worker import WorkerConfig, run_worker

__all__ = ["STAGES", "main"]

STAGES = ("finish",)


def main(config: WorkerConfig) -> int:
    """Serve viewpoint tasks until SIGTERM."""
    from vantage.tasks import run_task

    return run_worker(config, run_task)
