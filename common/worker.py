"""The worker loop every stage worker shares: lease, heartbeat, compute, store outputs, complete.

A worker pulls work with a long-polled lease query, so any number of workers share a queue
without a broker. While it computes, a thread heartbeats its lease; a heartbeat's reply names
the leases lost (a cancel), and a task computed in a `TaskProcess` is then stopped at once. On
SIGTERM it stops leasing, lets the task in hand finish for ``drain_s`` (heartbeating), stops it
if it runs on (or at a second SIGTERM), then closes its session. Blobs it fetched are cached,
so a worker reads the mesh and sample of a job once however many shards it runs. A finished
result is kept: its complete is sent again under the same lease, with backoff, until the
dispatcher accepts it or refuses it for good; lost transport is counted apart from task errors.
"""

from __future__ import annotations

import base64
import logging
import os
import random
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from common.bus import Bus, BusConfig, NoReplyError, open_bus
from common.errors import VantageError
from common.task_process import TaskInterruptedError, TaskProcess
from common.wire import (
    INLINE_BLOB_BYTES,
    Ack,
    BlobPutReply,
    CompleteRequest,
    ErrorReply,
    FailRequest,
    Heartbeat,
    HeartbeatReply,
    LeaseReply,
    LeaseRequest,
    Stage,
    TaskLease,
    WireError,
)

__all__ = [
    "FINAL_ERRORS",
    "TaskResult",
    "Worker",
    "WorkerConfig",
    "WorkerCounts",
    "default_worker_id",
    "run_worker",
]

log = logging.getLogger("vantage.worker")

R = TypeVar("R")

#: Error codes after which sending the same answer again cannot help: the lease is gone
#: (`lease_lost`: taken back, or already recorded), the task is gone (`not_found`), the
#: dispatcher refused it on purpose (`refused`, `conflict`, `over_limit`), or it rejects these
#: very bytes (`malformed`, `too_large`, `unknown_version`). Any other code (`internal`: the
#: dispatcher failed while handling it, e.g. its storage) may go through later, same lease.
FINAL_ERRORS = frozenset(
    {
        "lease_lost",
        "forbidden",
        "not_found",
        "refused",
        "malformed",
        "too_large",
        "unknown_version",
        "conflict",
        "over_limit",
    }
)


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
    #: After SIGTERM, how long the task in hand may take to finish before it is stopped (s;
    #: a task in a task process only) and its lease given back with the session.
    drain_s: float = 2.0
    #: Where the MCAP audit trail of this worker goes; None records nothing.
    audit_dir: Path | None = None
    #: How long one complete, fail or blob put waits for the dispatcher's reply (s).
    answer_timeout_s: float = 5.0
    #: How long a finished task's answer is retried before the lease is left to expire (s).
    answer_give_up_s: float = 600.0


def _backoff(attempt: int) -> float:
    """Seconds before retry ``attempt`` (0, 1, ...): exponential, capped at 5 s, jittered so
    the workers of a cluster do not all answer a returning dispatcher at once."""
    return min(0.25 * 2**attempt, 5.0) * random.uniform(0.5, 1.0)


@dataclass
class WorkerCounts:
    """What went wrong, by whose fault: task errors are the work's, the others are not."""

    tasks: int = 0
    task_errors: int = 0
    #: Requests that met no reply (router restart, dispatcher frozen or down).
    transport_losses: int = 0
    #: Retryable error replies of the dispatcher itself (``internal``).
    dispatcher_errors: int = 0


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

    def __init__(
        self,
        bus: Bus,
        config: WorkerConfig,
        compute: Compute,
        *,
        process: TaskProcess | None = None,
    ) -> None:
        self.bus, self.config, self.compute = bus, config, compute
        #: Where tasks are computed when they must be stoppable at once; None is in process.
        self.process = process
        #: The configured name plus this process's id: a restarted worker is a new
        #: incarnation, so the departure of the old one never takes back the new one's leases.
        self.worker_id = f"{config.worker_id}.{os.getpid()}"
        self.keys = bus.keys
        self._stopping = threading.Event()
        self._done = threading.Event()  # the main loop is over: heartbeats may stop
        self._cache = _BlobCache(config.cache_bytes)
        self._held: dict[str, float] = {}  # lease id -> heartbeat interval (s)
        self._held_lock = threading.Lock()
        #: Lease ids the dispatcher said it no longer holds for us (heartbeat replies).
        self._lost: set[str] = set()
        self._abort = threading.Event()  # stop the task in hand now, without draining
        self.counts = WorkerCounts()

    def stop(self) -> None:
        """Stop leasing; the task in hand is finished first."""
        self._stopping.set()

    def abort(self) -> None:
        """Stop leasing and stop the task in hand now (in a task process); its lease is given
        back when this worker's session closes."""
        self._abort.set()
        self._stopping.set()

    def _why_stop(self, task: TaskLease) -> str | None:
        """Why the task in hand must stop now, if it must."""
        if task.lease_id in self._lost:
            return "its lease is no longer held (the job was cancelled, or the lease lapsed)"
        if self._abort.is_set():
            return "the worker was told to stop now"
        return None

    def _compute(self, task: TaskLease) -> TaskResult:
        """Compute a task, in the task process when there is one (so it can be stopped)."""
        if self.process is None:
            return self.compute(task, self._fetch)
        return self.process.run(task, self._fetch, lambda: self._why_stop(task))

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
                    if isinstance(exc, NoReplyError):
                        self.counts.transport_losses += 1
                    log.warning("lease failed (%s); retrying", exc)
                    self._stopping.wait(0.5)
                    continue
            if task is not None:
                task = self._run_one(task)  # the next task, when the complete brought one
        self._stopping.set()
        self._done.set()
        beat.join()
        c = self.counts
        log.info(
            "worker %s done: %d tasks, %d task errors; not the tasks' fault: %d transport "
            "losses, %d dispatcher errors",
            self.worker_id,
            c.tasks,
            c.task_errors,
            c.transport_losses,
            c.dispatcher_errors,
        )

    def _run_one(self, task: TaskLease) -> TaskLease | None:
        """Run one task and answer for it; return the next task if the answer brought one."""
        with self._held_lock:
            self._held[task.lease_id] = min(self.config.heartbeat_s, task.ttl_ms / 4000)
        answer: Ack | LeaseReply | None = None
        self.counts.tasks += 1
        try:
            try:
                if self.config.task_delay_ms:
                    time.sleep(self.config.task_delay_ms / 1000)
                result = self._compute(task)
                small = {n: d for n, d in result.blobs.items() if len(d) <= INLINE_BLOB_BYTES}
                outputs = {
                    name: self._put_blob(data, task.task_id)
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
            except TaskInterruptedError as exc:  # nothing to answer: the lease is not ours
                log.warning("%s", exc)
            except NoReplyError as exc:  # a blob put or fetch gave up: not the task's fault
                log.error(
                    "gave up on %s: %s; its lease lapses and it is requeued", task.task_id, exc
                )
            except VantageError as exc:
                self._report_failure(task, exc, retryable=exc.retryable)
            except Exception as exc:  # an unexpected error is worth another attempt
                log.exception("task %s failed", task.task_id)
                self._report_failure(task, exc, retryable=True)
        finally:
            with self._held_lock:
                self._held.pop(task.lease_id, None)
                self._lost.discard(task.lease_id)
        return answer.task if isinstance(answer, LeaseReply) else None

    def _report_failure(self, task: TaskLease, exc: Exception, *, retryable: bool) -> None:
        """Tell the dispatcher a task failed, and whether another attempt may help."""
        self.counts.task_errors += 1
        failure = FailRequest(
            lease_id=task.lease_id,
            task_id=task.task_id,
            error_type=getattr(exc, "error_type", type(exc).__name__),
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
        """Send a complete/fail under its lease until accepted; None if refused for good (or
        given up on: the lease TTL then takes the task back)."""
        what = "complete" if isinstance(message, CompleteRequest) else "fail"
        losses = self.counts.transport_losses
        try:
            return self._persist(
                what,
                message.task_id,
                lambda: self.bus.request(
                    key, message, reply_model, timeout_s=self.config.answer_timeout_s
                ),
            )
        except WireError as exc:  # a final refusal, or an error that outlasted the give-up time
            final = "refused" if exc.reply.error in FINAL_ERRORS else "given up on"
            log.warning("%s %s %s (%s): %s", what, message.task_id, final, *_said(exc))
            if self.counts.transport_losses > losses:
                log.info(
                    "%s %s: a try whose reply was lost may have been recorded",
                    what,
                    message.task_id,
                )
        except NoReplyError as exc:
            log.error("gave up answering for %s: %s", message.task_id, exc)
        return None

    def _persist(self, what: str, about: str, send: Callable[[], R]) -> R:
        """Call ``send`` (``what`` for task or blob ``about``) until it succeeds, retrying lost
        replies and non-final error replies with backoff; raise a final refusal, or the last
        error once ``answer_give_up_s`` has passed."""
        give_up = time.monotonic() + self.config.answer_give_up_s
        attempt = 0
        while True:
            try:
                return send()
            except WireError as exc:
                if exc.reply.error in FINAL_ERRORS or time.monotonic() >= give_up:
                    raise
                self.counts.dispatcher_errors += 1
                cause = f"dispatcher error ({exc})"
            except NoReplyError as exc:
                if time.monotonic() >= give_up:
                    raise
                self.counts.transport_losses += 1
                cause = f"transport lost ({exc})"
            delay = _backoff(attempt)
            log.warning(
                "%s for %s: %s; retry %d in %.1f s under the same lease (transport losses %d)",
                what,
                about,
                cause,
                attempt + 1,
                delay,
                self.counts.transport_losses,
            )
            time.sleep(delay)
            attempt += 1

    def _fetch(self, sha: str) -> bytes:
        """A blob by hash; one that met no reply is fetched again (the transport's fault, not
        the task's), a missing one raises."""
        return self._cache.get(sha, lambda s: self._persist("fetch", s, lambda: self._load_blob(s)))

    def _load_blob(self, sha: str) -> bytes:
        data = self.bus.request_raw(self.keys.blob(sha), b"", timeout_s=30.0)
        # no blob starts like an error reply: array blobs start with a magic, JSON ones with
        # other keys
        if data.startswith(b'{"v":1,"error"'):
            raise WireError(ErrorReply.model_validate_json(data))
        return data

    def _put_blob(self, data: bytes, task_id: str) -> str:
        """Store an output blob at the dispatcher, retried like an answer (it is one's part)."""
        return self._persist(
            "blob put",
            task_id,
            lambda: self.bus.request(self.keys.blob_put, data, BlobPutReply, timeout_s=30.0),
        ).sha256

    def _heartbeat_loop(self) -> None:
        # runs until the main loop is over, so a task leased while draining still heartbeats
        while not self._done.is_set():
            with self._held_lock:
                held = dict(self._held)
            if held:
                try:  # a query, not a put: lease ids reach the dispatcher and no one else
                    beat = self.bus.request(
                        self.keys.heartbeat,
                        Heartbeat(worker_id=self.worker_id, lease_ids=tuple(held)),
                        HeartbeatReply,
                        timeout_s=max(min(held.values()), 1.0),
                    )
                    with self._held_lock:
                        self._lost.update(lease for lease in beat.lost if lease in self._held)
                except Exception:  # a failed beat must not end the beating; the TTL has slack
                    log.exception("heartbeat failed")
            # beat as often as the tightest lease needs; idle, just watch for new leases
            self._done.wait(min(held.values(), default=0.05))


def _said(exc: WireError) -> tuple[str, str]:
    """An error reply's code and message, for the log."""
    return exc.reply.error, exc.reply.message


def _unbound(task: TaskLease, fetch: Callable[[str], bytes]) -> TaskResult:
    raise RuntimeError("worker compute used before the factory made it")


def _stop_on(
    event: threading.Event, urgent: threading.Event, worker: Worker, drain_s: float
) -> None:
    """Stop ``worker`` once ``event`` is set (a shutdown signal: drain), and abort it after
    ``drain_s``, or at once when ``urgent`` is (a second signal: stop the task in hand now)."""
    event.wait()
    worker.stop()
    urgent.wait(drain_s)
    worker.abort()


def run_worker(
    config: WorkerConfig,
    compute: Compute | None = None,
    *,
    factory: Callable[[Bus, Worker], Compute] | None = None,
    isolated: bool = False,
) -> int:
    """Run a worker until SIGTERM or SIGINT, then drain for up to ``config.drain_s`` and close;
    a task still running then (or at a second signal) is stopped.

    Give ``compute``, or a ``factory`` that makes it from the open bus and the worker, for a
    stage that also publishes beside its results (the robot bridge). With ``isolated``,
    ``compute`` (picklable) runs in a `TaskProcess`, so that a cancel or a lost lease stops
    its task within a heartbeat, and heartbeats never wait on a C extension's GIL.
    """
    if (compute is None) == (factory is None):
        raise ValueError("give compute or factory, not both or neither")
    if isolated and compute is None:
        raise ValueError("an isolated worker needs a picklable compute, not a factory")
    from common.audit import AuditRecorder
    from common.signals import shutdown_event, urgent_event

    stop, urgent = shutdown_event(), urgent_event()
    recorder = (
        AuditRecorder(config.audit_dir, f"{config.worker_id}.{os.getpid()}")
        if config.audit_dir
        else None
    )
    process = TaskProcess(compute) if isolated and compute is not None else None
    try:
        if process is not None:
            process.start()  # its imports overlap the session's start
        with open_bus(config.bus, recorder) as bus:
            worker = Worker(bus, config, compute or _unbound, process=process)
            if factory is not None:
                worker.compute = factory(bus, worker)
            watcher = threading.Thread(
                target=_stop_on, args=(stop, urgent, worker, config.drain_s), daemon=True
            )
            watcher.start()
            worker.run()
    finally:
        if process is not None:
            process.close()
        if recorder is not None:
            recorder.close()
    return 0
