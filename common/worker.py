"""The worker loop every stage worker shares: lease, heartbeat, compute, store outputs, complete.

A worker pulls work with a long-polled lease query, so any number of workers share a queue
without a broker. While it computes, a thread heartbeats its lease. On SIGTERM it stops leasing,
finishes (and heartbeats) what it holds, then closes its session. Blobs it fetched are cached,
so a worker reads the mesh and sample of a job once however many shards it runs.
"""

from __future__ import annotations

import base64
import logging
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from common.bus import Bus, BusConfig, NoReplyError, open_bus
from common.errors import VantageError
from common.wire import (
    INLINE_BLOB_BYTES,
    Ack,
    BlobPutReply,
    CompleteRequest,
    ErrorReply,
    FailRequest,
    Heartbeat,
    LeaseReply,
    LeaseRequest,
    Stage,
    TaskLease,
    WireError,
)

__all__ = ["TaskResult", "Worker", "WorkerConfig", "default_worker_id", "run_worker"]

log = logging.getLogger("vantage.worker")


class TaskResult(Protocol):
    """What a compute function returns: output blobs by name and small JSON facts."""

    blobs: dict[str, bytes]
    facts: dict[str, Any]


Compute = Callable[[TaskLease, Callable[[str], bytes]], TaskResult]


def default_worker_id(kind: str) -> str:
    """``<kind>-<host>``: with the pid the worker adds, tells an operator where to look."""
    return f"{kind}-{socket.gethostname()}"


@dataclass(frozen=True)
class WorkerConfig:
    """Settings of one worker process."""

    bus: BusConfig
    kind: str
    stages: tuple[Stage, ...]
    worker_id: str
    #: How long one lease query waits for work at the dispatcher (ms).
    wait_ms: int = 2_000
    #: Bytes of fetched blobs kept in memory.
    cache_bytes: int = 512 * 1024 * 1024
    #: Added to every task, for drills of slow work and failures (ms); 0 in production.
    task_delay_ms: int = 0
    #: Longest interval between heartbeats (s); never more than a quarter of a lease's TTL.
    heartbeat_s: float = 1.0
    #: Where the MCAP audit trail of this worker goes; None records nothing.
    audit_dir: Path | None = None


class _BlobCache:
    """Least-recently-used blob bytes, bounded by total size."""

    def __init__(self, limit: int) -> None:
        self._limit = limit
        self._items: OrderedDict[str, bytes] = OrderedDict()
        self._size = 0

    def get(self, sha: str, load: Callable[[str], bytes]) -> bytes:
        if sha in self._items:
            self._items.move_to_end(sha)
            return self._items[sha]
        data = load(sha)
        self._items[sha] = data
        self._size += len(data)
        while self._size > self._limit and len(self._items) > 1:
            _, old = self._items.popitem(last=False)
            self._size -= len(old)
        return data


class Worker:
    """Runs leased tasks of its stages through ``compute`` until stopped."""

    def __init__(self, bus: Bus, config: WorkerConfig, compute: Compute) -> None:
        self.bus, self.config, self.compute = bus, config, compute
        #: The configured name plus this process's id: a restarted worker is a new
        #: incarnation, so the departure of the old one never takes back the new one's leases.
        self.worker_id = f"{config.worker_id}.{os.getpid()}"
        self.keys = bus.keys
        self._stopping = threading.Event()
        self._done = threading.Event()  # the main loop is over: heartbeats may stop
        self._cache = _BlobCache(config.cache_bytes)
        self._held: dict[str, float] = {}  # lease id -> heartbeat interval (s)
        self._held_lock = threading.Lock()

    def stop(self) -> None:
        """Stop leasing; the task in hand is finished first."""
        self._stopping.set()

    def run(self) -> None:
        """Lease and run tasks until `stop` is called."""
        self.bus.liveliness_token(self.keys.alive(self.config.kind, self.worker_id))
        beat = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        beat.start()
        request = LeaseRequest(
            worker_id=self.worker_id,
            stages=self.config.stages,
            wait_ms=self.config.wait_ms,
        )
        self._lease_request = request
        task: TaskLease | None = None
        while task is not None or not self._stopping.is_set():  # a task in hand is finished
            if task is None:
                try:
                    task = self.bus.request(
                        self.keys.lease,
                        request,
                        LeaseReply,
                        timeout_s=self.config.wait_ms / 1000 + 5,
                    ).task
                except (NoReplyError, WireError) as exc:
                    log.warning("lease failed (%s); retrying", exc)
                    self._stopping.wait(0.5)
                    continue
            if task is not None:
                task = self._run_one(task)  # the next task, when the complete brought one
        self._stopping.set()
        self._done.set()
        beat.join()

    def _run_one(self, task: TaskLease) -> TaskLease | None:
        """Run one task and answer for it; return the next task if the answer brought one."""
        with self._held_lock:
            self._held[task.lease_id] = min(self.config.heartbeat_s, task.ttl_ms / 4000)
        answer: Ack | LeaseReply | None = None
        try:
            try:
                if self.config.task_delay_ms:
                    time.sleep(self.config.task_delay_ms / 1000)
                result = self.compute(task, self._fetch)
                small = {n: d for n, d in result.blobs.items() if len(d) <= INLINE_BLOB_BYTES}
                outputs = {
                    name: self._put_blob(data)
                    for name, data in result.blobs.items()
                    if name not in small
                }
                more = None if self._stopping.is_set() else self._lease_request
                answer = self._answer(
                    self.keys.complete,
                    CompleteRequest(
                        lease_id=task.lease_id,
                        task_id=task.task_id,
                        outputs=outputs,
                        inline={n: base64.b64encode(d).decode() for n, d in small.items()},
                        facts=result.facts,
                        next=more,
                    ),
                    LeaseReply if more is not None else Ack,
                )
            except VantageError as exc:
                self._report_failure(task, exc, retryable=exc.retryable)
            except Exception as exc:  # an unexpected error is worth another attempt
                log.exception("task %s failed", task.task_id)
                self._report_failure(task, exc, retryable=True)
        finally:
            with self._held_lock:
                self._held.pop(task.lease_id, None)
        return answer.task if isinstance(answer, LeaseReply) else None

    def _report_failure(self, task: TaskLease, exc: Exception, *, retryable: bool) -> None:
        """Tell the dispatcher a task failed, and whether another attempt may help."""
        failure = FailRequest(
            lease_id=task.lease_id,
            task_id=task.task_id,
            error_type=type(exc).__name__,
            message=str(exc),
            retryable=retryable,
        )
        self._answer(self.keys.fail, failure, Ack)

    def _answer(
        self,
        key: str,
        message: CompleteRequest | FailRequest,
        reply_model: type[Ack] | type[LeaseReply],
    ) -> Ack | LeaseReply | None:
        """Send a complete/fail, retrying while the dispatcher is unreachable; None if refused."""
        for attempt in range(20):
            try:
                return self.bus.request(key, message, reply_model, timeout_s=5.0)
            except WireError as exc:  # refused: the lease was lost, someone else has it
                log.warning("%s refused: %s", message.task_id, exc.reply.message)
                return None
            except NoReplyError:
                time.sleep(min(0.25 * 2**attempt, 2.0))
        log.error("gave up answering for %s: dispatcher unreachable", message.task_id)
        return None

    def _fetch(self, sha: str) -> bytes:
        return self._cache.get(sha, self._load_blob)

    def _load_blob(self, sha: str) -> bytes:
        data = self.bus.request_raw(self.keys.blob(sha), b"", timeout_s=30.0)
        # no blob starts like an error reply: array blobs start with a magic, JSON ones with
        # other keys
        if data.startswith(b'{"v":1,"error"'):
            raise WireError(ErrorReply.model_validate_json(data))
        return data

    def _put_blob(self, data: bytes) -> str:
        return self.bus.request(self.keys.blob_put, data, BlobPutReply, timeout_s=30.0).sha256

    def _heartbeat_loop(self) -> None:
        # runs until the main loop is over, so a task leased while draining still heartbeats
        while not self._done.is_set():
            with self._held_lock:
                held = dict(self._held)
            if held:
                try:
                    self.bus.put(
                        self.keys.heartbeat(self.worker_id),
                        Heartbeat(worker_id=self.worker_id, lease_ids=tuple(held)).to_bytes(),
                    )
                except Exception:  # a failed beat must not end the beating; the TTL has slack
                    log.exception("heartbeat failed")
            # beat as often as the tightest lease needs; idle, just watch for new leases
            self._done.wait(min(held.values(), default=0.05))


def _unbound(task: TaskLease, fetch: Callable[[str], bytes]) -> TaskResult:
    raise RuntimeError("worker compute used before the factory made it")


def _stop_on(event: threading.Event, worker: Worker) -> None:
    """Stop ``worker`` once ``event`` is set (a shutdown signal arrived)."""
    event.wait()
    worker.stop()


def run_worker(
    config: WorkerConfig,
    compute: Compute | None = None,
    *,
    factory: Callable[[Bus, Worker], Compute] | None = None,
) -> int:
    """Run a worker until SIGTERM or SIGINT, then drain and close.

    Give ``compute``, or a ``factory`` that makes it from the open bus and the worker, for a
    stage that also publishes beside its results (the robot bridge).
    """
    if (compute is None) == (factory is None):
        raise ValueError("give compute or factory, not both or neither")
    from common.audit import AuditRecorder
    from common.signals import shutdown_event

    stop = shutdown_event()
    recorder = (
        AuditRecorder(config.audit_dir, f"{config.worker_id}.{os.getpid()}")
        if config.audit_dir
        else None
    )
    try:
        with open_bus(config.bus, recorder) as bus:
            worker = Worker(bus, config, compute or _unbound)
            if factory is not None:
                worker.compute = factory(bus, worker)
            watcher = threading.Thread(target=_stop_on, args=(stop, worker), daemon=True)
            watcher.start()
            worker.run()
    finally:
        if recorder is not None:
            recorder.close()
    return 0
