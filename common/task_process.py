"""Tasks computed in a child process, so that a task can be stopped at once.

A worker's compute runs in one long-lived child (started with ``spawn``, so it shares no
threads or sockets with the worker's zenoh session). The worker keeps its bus, heartbeats and
blob cache: the child asks it for blobs over a pipe. Stopping a task (its job was cancelled,
its lease lost, the worker told to stop now) kills the child, which a C extension holding the
GIL cannot delay, and the next task gets a fresh one. The child ignores SIGINT and SIGTERM (the
worker decides) and dies with the worker (``PR_SET_PDEATHSIG`` on Linux).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from common.errors import VantageError
from common.wire import TaskLease

__all__ = ["TaskInterruptedError", "TaskProcess", "TaskProcessError"]

log = logging.getLogger("vantage.worker")

#: How often the worker looks for the child's answer or a reason to stop it (s).
POLL_S = 0.05

Compute = Callable[[TaskLease, Callable[[str], bytes]], Any]


class TaskInterruptedError(VantageError):
    """Raised when a task was stopped before it finished (cancelled, lease lost, shutdown)."""

    def __init__(self, task_id: str, why: str) -> None:
        self.task_id = task_id
        self.why = why
        super().__init__(f"task {task_id} stopped: {why}")


class TaskProcessError(VantageError):
    """Raised for an error the task raised in the child: its type, message and whether
    another attempt may help, as the child reported them."""

    def __init__(self, error_type: str, message: str, retryable: bool, expected: bool) -> None:
        self.error_type = error_type
        self.retryable = retryable
        #: A `VantageError` (a bad mesh, say) rather than a bug: no traceback in the log.
        self.expected = expected
        super().__init__(message)


@dataclass
class _Result:
    """What a compute function returns, rebuilt from the child's answer."""

    blobs: dict[str, bytes]
    facts: dict[str, Any]


class TaskProcess:
    """One child process computing tasks with ``compute`` (a picklable, module-level callable
    or `functools.partial` of one)."""

    def __init__(self, compute: Compute) -> None:
        self._compute = compute
        self._context = multiprocessing.get_context("spawn")
        self._child: Any = None
        self._conn: Connection | None = None

    def start(self) -> None:
        """Start the child now (it imports the stage's code once), rather than at the first task."""
        if self._child is not None and self._child.is_alive():
            return
        parent, child = self._context.Pipe()
        self._child = self._context.Process(
            target=_serve, args=(child, self._compute), name="vantage-task", daemon=True
        )
        self._child.start()
        child.close()
        self._conn = parent

    def run(
        self,
        task: TaskLease,
        fetch: Callable[[str], bytes],
        stop: Callable[[], str | None],
    ) -> _Result:
        """Compute ``task`` in the child, answering its blob requests with ``fetch``; when
        ``stop()`` names a reason, kill the child and raise `TaskInterruptedError`."""
        self.start()
        conn = self._conn
        assert conn is not None
        conn.send(task.model_dump_json())
        while True:
            why = stop()
            if why is not None:
                self.kill()
                raise TaskInterruptedError(task.task_id, why)
            if not conn.poll(POLL_S):
                if not self._child.is_alive():
                    self._lost(task)
                continue
            try:
                message = conn.recv()
            except EOFError:
                self._lost(task)
            kind = message[0]
            if kind == "fetch":
                conn.send(fetch(message[1]))
            elif kind == "done":
                return _Result(message[1], message[2])
            else:
                _, error_type, text, retryable, expected, trace = message
                if not expected:
                    log.error("task %s failed in the child:\n%s", task.task_id, trace)
                raise TaskProcessError(error_type, text, retryable, expected)

    def _lost(self, task: TaskLease) -> None:
        """The child died under a task (out of memory, a crash in C code): say so, start over."""
        code = self._child.exitcode
        self.kill()
        raise TaskProcessError(
            "ChildProcessError",
            f"the task's process died (exit code {code}) while computing {task.task_id}",
            retryable=True,
            expected=False,
        )

    def kill(self) -> None:
        """Kill the child at once (SIGKILL); the next task starts a new one."""
        if self._child is not None:
            if self._child.is_alive():
                self._child.kill()
            self._child.join(timeout=5)
        if self._conn is not None:
            self._conn.close()
        self._child, self._conn = None, None

    def close(self) -> None:
        """End the child: it leaves its loop when its pipe closes."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._child is not None:
            self._child.join(timeout=5)
            if self._child.is_alive():
                self._child.kill()
                self._child.join(timeout=5)
            self._child = None


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a no-op elsewhere)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _serve(conn: Connection, compute: Compute) -> None:
    """The child's loop: a task in, its blob requests out, its result or error out."""
    _die_with_parent()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)

    def fetch(sha: str) -> bytes:
        conn.send(("fetch", sha))
        data: bytes = conn.recv()
        return data

    while True:
        try:
            task = TaskLease.model_validate_json(conn.recv())
        except EOFError:
            return
        started = time.monotonic()
        try:
            result = compute(task, fetch)
            conn.send(("done", dict(result.blobs), dict(result.facts)))
        except Exception as exc:
            expected = isinstance(exc, VantageError)
            retryable = exc.retryable if isinstance(exc, VantageError) else True
            trace = traceback.format_exc()
            conn.send(("error", type(exc).__name__, str(exc), retryable, expected, trace))
        log.debug("task %s took %.2f s", task.task_id, time.monotonic() - started)
