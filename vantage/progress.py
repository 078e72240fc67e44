"""Progress display for long runs (rich, on stderr): one bar per pipeline stage, the cover
stage by region and step, a note before numba's first compile, and one bar of named tasks."""

from __future__ import annotations

import ast
import hashlib
import pickle
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import core.viewpoints

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress as Bars
    from rich.progress import TaskID

    from core.pipeline import Progress

__all__ = ["COMPILE_NOTE", "TaskShow", "kernels_cold", "stage_progress", "task_progress"]

#: What the display says before the cover method's kernels compile (numba's cache is cold).
COMPILE_NOTE = "compiling the cover method's kernels (first run only, about a minute)…"

#: Where the cover method's compiled kernels live (numba caches them beside the source).
KERNELS_DIR = Path(core.viewpoints.__file__).parent


def _cached_kernels(source: str) -> list[tuple[str, int]]:
    """Name and first line of every ``@njit(cache=True)`` function of a module's source: what
    numba's cache index files are named after."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.FunctionDef):
            continue
        for deco in node.decorator_list:
            if isinstance(deco, ast.Call) and any(
                k.arg == "cache" and isinstance(k.value, ast.Constant) and k.value.value is True
                for k in deco.keywords
            ):
                found.append((node.name, node.decorator_list[0].lineno))
    return found


def _index_fresh(index: Path, digest: bytes, numba_version: str) -> bool:
    """Whether numba's cache index ``index`` holds code compiled from the source whose SHA-256
    is ``digest``, by this numba: numba's own test (its version, then the source hash it
    keeps as the index's stamp), without unpickling the index's numba types."""
    try:
        with index.open("rb") as stream:
            if pickle.load(stream) != numba_version:
                return False
            return digest in stream.read()
    except (OSError, EOFError, pickle.UnpicklingError):
        return False


def kernels_cold(directory: Path = KERNELS_DIR) -> bool:
    """Whether some cached numba kernel of the modules in ``directory`` has no fresh compiled
    copy in its ``__pycache__``, so that its first call compiles it (about a minute for the
    cover method's)."""
    numba_version = version("numba")
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    for source in sorted(directory.glob("*.py")):
        text = source.read_bytes()
        if b"cache=True" not in text:
            continue
        digest = hashlib.sha256(text).digest()
        for name, line in _cached_kernels(text.decode()):
            index = directory / "__pycache__" / f"{source.stem}.{name}-{line}.{tag}.nbi"
            if not _index_fresh(index, digest, numba_version):
                return True
    return False


class TaskShow(Protocol):
    """What `task_progress` yields: ``show(what, done, total)``, the last two optional."""

    def __call__(self, what: str, done: int = 0, total: int | None = None) -> None: ...


def _console(console: Console | None) -> Console:
    """The console given, or one on stderr."""
    from rich.console import Console

    return console if console is not None else Console(stderr=True)


@contextmanager
def stage_progress(
    label: str,
    *,
    enabled: bool = True,
    console: Console | None = None,
    kernels: Path = KERNELS_DIR,
) -> Iterator[Progress]:
    """Yield a pipeline progress callback that drives a rich progress display (on stderr unless
    ``console`` is given): a bar per stage; the cover stage's regions, with the step under way
    (``"cover/<step>"`` events); and a note when its kernels (in ``kernels``) are about to
    compile."""
    if not enabled:
        yield lambda stage, done, total: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
    from rich.progress import Progress as Bars

    with Bars(
        TextColumn(f"[bold]{label}[/] {{task.description:>10}}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[step]}"),
        console=_console(console),
        transient=False,
    ) as bars:
        yield _StageDisplay(bars, kernels).update


class _StageDisplay:
    """The bars of `stage_progress` and what they remember between events."""

    def __init__(self, bars: Bars, kernels: Path) -> None:
        self.bars = bars
        self.kernels = kernels
        self.tasks: dict[str, TaskID] = {}  # a bar per stage, in the order they start
        self.done: dict[str, int] = {}
        self.compiling = ""
        self.cover_started = False
        self.region_start = time.perf_counter()

    def update(self, stage: str, done: int, total: int) -> None:
        """One pipeline event: ``(stage, done, total)``, or a step ``("<stage>/<step>", ...)``."""
        stage, _, step = stage.partition("/")
        if stage not in self.tasks:
            self.tasks[stage] = self.bars.add_task(stage, total=total, step="")
        task = self.tasks[stage]
        if stage == "cover" and not self.cover_started:
            self._cover_started()
        before, self.done[stage] = self.done.get(stage, 0), done
        self.bars.update(task, completed=done, total=total)
        if step == "merge":
            self.bars.update(task, step="merging the regions")
        elif step:
            self.bars.update(task, step=f"region {done + 1}/{total}: {step}{self.compiling}")
        elif done >= total:
            self.bars.update(task, step="")
        if stage == "cover" and not step and done > before:
            self._region_done(done, total)
        self.bars.refresh()  # events are seconds apart: show each at once

    def _cover_started(self) -> None:
        """The cover stage begins: say so when its kernels are about to compile."""
        self.cover_started = True
        self.region_start = time.perf_counter()
        if kernels_cold(self.kernels):
            self.compiling = " (compiling kernels)"
            self.bars.console.print(COMPILE_NOTE)

    def _region_done(self, done: int, total: int) -> None:
        """A region of the cover stage finished: one line (when there are several), and the
        kernels are compiled by now."""
        now = time.perf_counter()
        if total > 1:
            self.bars.console.print(
                f"cover: region {done}/{total} done ({now - self.region_start:.1f} s)"
            )
        self.region_start = now
        self.compiling = ""


@contextmanager
def task_progress(
    label: str, *, enabled: bool = True, console: Console | None = None
) -> Iterator[TaskShow]:
    """Yield ``show(what, done, total)``: one rich bar (on stderr unless ``console`` is given)
    saying what is under way, gone when the work is done. Without a total the bar pulses; each
    new total starts the bar (and its clock) afresh."""
    if not enabled:
        yield lambda what, done=0, total=None: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns: list[Any] = [
        TextColumn(f"[bold]{label}[/]"),
        BarColumn(bar_width=24),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.description}"),
    ]
    with Progress(*columns, console=_console(console), transient=True) as bars:
        yield _TaskBar(bars).show


class _TaskBar:
    """The one bar of `task_progress`, started afresh when its total changes."""

    def __init__(self, bars: Bars) -> None:
        self.bars = bars
        self.total: int | None = None
        self.task = bars.add_task("", total=None)

    def show(self, what: str, done: int = 0, total: int | None = None) -> None:
        """Say ``what`` is under way, ``done`` of ``total`` (None: not counted)."""
        if total != self.total:
            self.bars.remove_task(self.task)
            self.task = self.bars.add_task(what, total=total)
            self.total = total
        self.bars.update(self.task, completed=done, description=what, refresh=True)
