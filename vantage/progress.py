"""Progress display for long runs (rich), one bar per pipeline stage."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from core.pipeline import STAGES, Progress

__all__ = ["stage_progress"]


@contextmanager
def stage_progress(label: str, *, enabled: bool = True) -> Iterator[Progress]:
    """Yield a pipeline progress callback that drives a rich progress display on stderr."""
    if not enabled:
        yield lambda stage, done, total: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(f"[bold]{label}[/] {{task.description:>10}}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=False,
    ) as bar:
        # the paper method's stages in order; another method's stages join as they start
        tasks = {s: bar.add_task(s, total=1, visible=False) for s in STAGES}

        def update(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.update(tasks[stage], completed=done, total=total, visible=True)

        yield update
