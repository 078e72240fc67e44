"""The dispatcher on the bus: queryables over the `Store`, long-polled leases, events.

A thin adapter: each handler decodes and validates a request, calls one store method, replies
and publishes the events the store reports. A request it cannot accept gets an `ErrorReply`
for that client only; the service keeps serving.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.bus import Bus, BusConfig, open_bus, reply
from common.errors import VantageError
from common.identity import Identity, IdentityError, Role, sender
from common.jobs import job_request_blobs
from common.wire import (
    MAX_MESSAGE_BYTES,
    Ack,
    BlobPutReply,
    CancelRequest,
    CompleteRequest,
    DeadLetter,
    DeadLettersReply,
    ErrorReply,
    Event,
    FailRequest,
    Heartbeat,
    HeartbeatReply,
    JobStatus,
    LeaseReply,
    LeaseRequest,
    Message,
    RedriveRequest,
    ResultReply,
    StatusRequest,
    SubmitReply,
    SubmitRequest,
    TaskLease,
    WireError,
    decode,
)
from core.admission import (
    AdmissionLimits,
    estimate_work,
    over_limit,
    over_namespace_limit,
    part_area_mm2,
)
from services.dispatcher.retry import RetryPolicy
from services.dispatcher.storage_health import StorageHealth, storage_fault
from services.dispatcher.store import Outcome, Store, open_store

__all__ = ["Dispatcher", "DispatcherConfig", "main"]

log = logging.getLogger("vantage.dispatcher")

#: Accepted completes and fails remembered by lease id, so a retry gets the same reply.
ANSWERS_KEPT = 4096

#: The verbs whose handling writes the store: one that succeeds shows the storage works.
_WRITES = frozenset({"submit", "complete", "fail", "heartbeat", "cancel", "redrive", "blob-put"})

#: The roles that may ask each verb on a secure bus; the router's access control already says
#: so (`common.acl`), and the dispatcher checks again rather than trust one configuration.
_ALLOWED: dict[str, frozenset[Role]] = {
    verb: frozenset(roles)  # type: ignore[arg-type]
    for verb, roles in {
        "submit": ("client",),
        "status": ("client", "operator", "bridge"),
        "result": ("client", "operator"),
        "cancel": ("client", "operator"),
        "dead-letters": ("operator",),
        "redrive": ("operator",),
        "lease": ("worker", "bridge"),
        "heartbeat": ("worker", "bridge"),
        "complete": ("worker", "bridge"),
        "fail": ("worker", "bridge"),
        "blob-put": ("worker", "bridge"),
        "blob": ("worker", "bridge"),
    }.items()
}


@dataclass(frozen=True)
class DispatcherConfig:
    """Settings of one dispatcher."""

    bus: BusConfig
    data_dir: Path
    #: A lease lapses this long after the last heartbeat (s), which catches a worker that
    #: hangs; a dead worker is caught sooner, by its liveliness token.
    lease_ttl_s: float = 30.0
    #: How often leases are checked for expiry and long polls for their deadline (s).
    tick_s: float = 0.05
    policy: RetryPolicy = field(default_factory=RetryPolicy)
    #: Where the MCAP audit trail of this dispatcher goes; None records nothing.
    audit_dir: Path | None = None
    #: The most work one job may ask for; a bigger one is refused at submit (`over_limit`).
    limits: AdmissionLimits = field(default_factory=AdmissionLimits)
    #: A ``postgresql://`` URL: the queue in that database, shared with other dispatchers;
    #: None keeps it in SQLite in ``data_dir`` (one dispatcher).
    store: str | None = None

    def __post_init__(self) -> None:
        if self.lease_ttl_s <= 4 * self.tick_s:
            raise ValueError(
                f"lease_ttl_s ({self.lease_ttl_s}) must exceed 4 × tick_s "
                f"({self.tick_s}); raise the TTL"
            )


@dataclass
class _Waiter:
    query: Any
    request: LeaseRequest
    deadline_ns: int


class Dispatcher:
    """Owns the queue: serves submit, lease, heartbeat, complete, fail, status and the rest."""

    def __init__(self, bus: Bus, store: Store, config: DispatcherConfig) -> None:
        self.bus, self.store, self.config = bus, store, config
        self.keys = bus.keys
        self._ttl_ns = int(config.lease_ttl_s * 1e9)
        self._waiters: deque[_Waiter] = deque()
        self._lock = threading.RLock()
        #: (sender, lease id) -> (reply, monotonic time) of accepted completes and fails,
        #: newest last: a retry gets its first reply, and no one else's
        self._answered: OrderedDict[tuple[str, str], tuple[Message, float]] = OrderedDict()
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, name="dispatcher-tick", daemon=True)
        self._storage = StorageHealth()

    def start(self) -> None:
        """Declare every queryable and subscriber, and start expiring leases."""
        k = self.keys
        routes: dict[str, tuple[type[Message] | None, Callable[[Any, str], Message | bytes]]] = {
            "submit": (SubmitRequest, self._submit),
            "complete": (CompleteRequest, self._complete),
            "fail": (FailRequest, self._fail),
            "heartbeat": (Heartbeat, self._heartbeat),
            "status": (StatusRequest, self._status),
            "cancel": (CancelRequest, self._cancel),
            "result": (StatusRequest, self._result),
            "dead-letters": (None, self._dead_letters),
            "redrive": (RedriveRequest, self._redrive),
            "blob-put": (None, self._blob_put),
        }
        for verb, (model, handler) in routes.items():
            self.bus.serve(k.served(verb), self._handler(verb, model, handler))
        self.bus.serve(k.served("lease"), self._lease_query)
        self.bus.serve(k.served("blob"), self._blob_get)
        self.bus.on_departure(f"{k.root}/alive/**", self._worker_gone)
        self._ticker.start()
        log.info("dispatcher serving %s (data in %s)", k.root, self.store.location)

    def stop(self) -> None:
        """Stop ticking and answer every held long poll with 'no task'."""
        self._stop.set()
        if self._ticker.is_alive():
            self._ticker.join()
        with self._lock:
            while self._waiters:
                reply(self._waiters.popleft().query, LeaseReply())

    # -- plumbing ----------------------------------------------------------------------------

    def _forbidden(self, verb: str, who: str) -> ErrorReply | None:
        """Why ``who`` may not ask ``verb``, on a secure bus; None when it may (or the bus is
        not secure, so no sender is authenticated)."""
        if not self.bus.config.secure:
            return None
        try:
            identity = Identity.parse(who)
        except IdentityError as exc:
            return ErrorReply(error="forbidden", message=str(exc))
        if identity.namespace != self.keys.namespace or identity.role not in _ALLOWED[verb]:
            return ErrorReply(
                error="forbidden",
                message=f"{who} ({identity.role} of {identity.namespace}) may not {verb} in "
                f"namespace {self.keys.namespace}",
            )
        return None

    def _handler(
        self,
        verb: str,
        model: type[Message] | None,
        handle: Callable[[Any, str], Message | bytes],
    ) -> Callable[[Any], None]:
        def serve(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            who = sender(str(query.key_expr))
            refusal = self._forbidden(verb, who)
            if refusal is not None:
                log.warning("refused %s from %s: %s", verb, who, refusal.message)
                reply(query, refusal)
                return
            try:
                request = decode(model, payload) if model is not None else payload
                if model is None and len(payload) > MAX_MESSAGE_BYTES:
                    raise WireError(
                        ErrorReply(
                            error="too_large", message=f"{len(payload)} bytes exceeds the limit"
                        )
                    )
                answer = handle(request, who)
                if verb in _WRITES:
                    self._storage.up()  # it was written: the storage takes writes again
            except WireError as exc:
                answer = exc.reply
            except Exception as exc:  # a bug must not take the queue down: report it
                answer = self._failed(query, exc)
            reply(query, answer)

        return serve

    def _failed(self, query: Any, exc: Exception) -> ErrorReply:
        """The reply to a request whose handling raised: `storage_unavailable` when the store
        cannot be written (said once in the log), else `internal` with the traceback logged."""
        if storage_fault(exc):
            self._storage.down(exc)
            return ErrorReply(
                error="storage_unavailable",
                message=f"the dispatcher cannot write its queue ({exc}); nothing was recorded: "
                "retry later, the dispatcher resumes by itself once its storage is back",
            )
        log.exception("handler for %s failed", query.key_expr)
        return ErrorReply(error="internal", message=f"{type(exc).__name__}: {exc}")

    def _publish(self, outcome: Outcome) -> None:
        now = time.time_ns()
        for event in outcome.events:
            body = {k: v for k, v in event.items() if v is not None}
            self.bus.put(self.keys.events(event["job_id"]), Event(**body, time_ns=now).to_bytes())
        if outcome.new_tasks:
            self._serve_waiters()

    def _refused(self, outcome: Outcome, kind: str = "refused") -> ErrorReply:
        return ErrorReply(error=kind, message=outcome.reason)  # type: ignore[arg-type]

    # -- handlers ----------------------------------------------------------------------------

    def _submit(self, request: SubmitRequest, who: str) -> Message:
        try:
            blobs = job_request_blobs(request)
        except ValueError as exc:
            raise WireError(
                ErrorReply(error="malformed", message=f"mesh_base64 is not valid base64: {exc}")
            ) from exc
        key = request.idempotency_key
        known = None if key is None else self.store.job_with_key(key)
        if known is not None:  # checked before admission and before any blob is stored
            shas = {name: hashlib.sha256(data).hexdigest() for name, data in blobs.items()}
            self._same_request(request, known, shas)
            return SubmitReply(job_id=known, duplicate=True)
        work = self._admit(request, blobs["mesh"])
        base = {name: self.store.put_blob(data) for name, data in blobs.items()}
        job_id, duplicate, outcome = self.store.submit(
            key, request.part_name, base, time.time_ns(), work, who
        )
        if duplicate:  # a submit with the same key came first, between the check and here
            self._same_request(request, job_id, base)
        self._publish(outcome)
        return SubmitReply(job_id=job_id, duplicate=duplicate)

    def _admit(self, request: SubmitRequest, mesh: bytes) -> int:
        """The job's estimated work (sample points), or `over_limit` when it exceeds the limits
        (the estimate and the limit named). A mesh that cannot be read is admitted as no work:
        its job fails at once, naming it."""
        try:
            area_mm2 = part_area_mm2(mesh, request.file_name, request.units)
        except (VantageError, OSError, ValueError) as exc:
            log.debug("no work estimate for %s: %s", request.file_name, exc)
            return 0
        estimate = estimate_work(area_mm2, request.camera, request.settings)
        why = over_limit(estimate, self.config.limits) or over_namespace_limit(
            estimate, self.store.running_work(), self.config.limits
        )
        if why is not None:
            raise WireError(ErrorReply(error="over_limit", message=f"{request.file_name}: {why}"))
        return round(estimate.sample_points)

    def _same_request(self, request: SubmitRequest, job_id: str, base: dict[str, str]) -> None:
        """Refuse an idempotency key reused with another request (`conflict`, naming the job
        it already names); the request and mesh blobs are content hashes, so equal is same."""
        job = self.store.job(job_id)
        if job is not None and json.loads(job["base_blobs"]) != base:
            raise WireError(
                ErrorReply(
                    error="conflict",
                    message=f"idempotency key {request.idempotency_key!r} already names job "
                    f"{job_id} ({job['part_name']}), submitted with a different request: use a "
                    f"new key for a new request",
                )
            )

    def _lease_query(self, query: Any) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        who = sender(str(query.key_expr))
        try:
            refusal = self._forbidden("lease", who)
            if refusal is not None:
                raise WireError(refusal)
            # the lease is held by the sender's identity: only it can renew or answer it
            request = decode(LeaseRequest, payload)
            request = request.model_copy(update={"worker_id": f"{who}/{request.worker_id}"})
        except WireError as exc:
            reply(query, exc.reply)
            return
        try:
            with self._lock:
                task = self._try_lease(request)
                if task is not None or request.wait_ms == 0:
                    reply(query, LeaseReply(task=task))
                    return
                deadline = time.time_ns() + request.wait_ms * 1_000_000
                self._waiters.append(_Waiter(query, request, deadline))
        except Exception as exc:  # answer rather than leave the worker waiting for nothing
            reply(query, self._failed(query, exc))

    def _try_lease(self, request: LeaseRequest) -> TaskLease | None:
        row = self.store.lease(request.stages, request.worker_id, self._ttl_ns, time.time_ns())
        if row is None:
            return None
        self._publish(
            Outcome(
                True,
                events=(
                    {
                        "job_id": row.job_id,
                        "kind": "leased",
                        "stage": row.stage,
                        "shard": row.shard,
                        "worker_id": request.worker_id,
                    },
                ),
            )
        )
        return TaskLease(
            lease_id=row.lease_id or "",
            task_id=row.id,
            job_id=row.job_id,
            stage=row.stage,
            shard=row.shard,  # type: ignore[arg-type]
            attempt=row.attempts,
            ttl_ms=int(self.config.lease_ttl_s * 1000),
            blobs=row.inputs,
        )

    def _serve_waiters(self) -> None:
        """Answer held long polls, oldest first: with a task when one is ready, or at deadline."""
        with self._lock:
            now = time.time_ns()
            keep: deque[_Waiter] = deque()
            try:
                while self._waiters:
                    waiter = self._waiters.popleft()
                    task = self._try_lease(waiter.request)
                    if task is not None:
                        reply(waiter.query, LeaseReply(task=task))
                    elif waiter.deadline_ns <= now:
                        reply(waiter.query, LeaseReply())
                    else:
                        keep.append(waiter)
            finally:  # an error part way must not lose the polls still parked
                keep.extend(self._waiters)
                self._waiters = keep

    def _heartbeat(self, beat: Heartbeat, who: str) -> Message:
        """Extend the sender's leases named (a lease id another identity holds is not), and
        name those no longer held, so that their worker stops computing them at once."""
        holder = f"{who}/{beat.worker_id}"
        held = self.store.heartbeat(beat.lease_ids, holder, self._ttl_ns, time.time_ns())
        return HeartbeatReply(lost=tuple(lease for lease in beat.lease_ids if lease not in held))

    def _worker_gone(self, token: str) -> None:
        """A worker's liveliness token dropped (it died): requeue its tasks at once, rather
        than after the lease TTL. A frozen worker keeps its token; the TTL catches it. The
        token's key is ``alive/<stage>/<identity>/<worker>``: the identity's own workers only."""
        worker = "/".join(token.rsplit("/", 2)[-2:])
        try:
            with self._lock:  # its parked long poll must not be handed the next task
                for waiter in [w for w in self._waiters if w.request.worker_id == worker]:
                    self._waiters.remove(waiter)
                    reply(waiter.query, LeaseReply())
            self._publish(self.store.release_worker(worker, time.time_ns()))
        except Exception:  # keep serving; the lease TTL still takes the tasks back
            log.exception("releasing departed worker %s failed", worker)

    def _once(self, who: str, lease_id: str, answer: Callable[[], Message]) -> Message:
        """Accept a complete or fail once per lease: a retry whose first reply was lost gets
        that reply again (with the same next lease, while it can still hold) not lease_lost."""
        with self._lock:
            if (who, lease_id) in self._answered:
                kept, at = self._answered[who, lease_id]
                stale = time.monotonic() - at > self.config.lease_ttl_s / 2
                return LeaseReply() if stale and isinstance(kept, LeaseReply) else kept
            answered = answer()
            if not isinstance(answered, ErrorReply):
                self._answered[who, lease_id] = (answered, time.monotonic())
                while len(self._answered) > ANSWERS_KEPT:
                    self._answered.popitem(last=False)
            return answered

    def _complete(self, request: CompleteRequest, who: str) -> Message:
        return self._once(who, request.lease_id, lambda: self._record_complete(request, who))

    def _record_complete(self, request: CompleteRequest, who: str) -> Message:
        outputs = dict(request.outputs)
        for name, text in request.inline.items():
            try:
                outputs[name] = self.store.put_blob(base64.b64decode(text, validate=True))
            except binascii.Error as exc:
                raise WireError(
                    ErrorReply(error="malformed", message=f"inline output {name!r}: {exc}")
                ) from exc
        outcome = self.store.complete(
            request.lease_id, request.task_id, outputs, request.facts, time.time_ns(), holder=who
        )
        if not outcome.ok:
            return self._refused(outcome, "lease_lost")
        self._publish(outcome)
        if request.next is not None:
            nxt = request.next.model_copy(update={"worker_id": f"{who}/{request.next.worker_id}"})
            with self._lock:
                return LeaseReply(task=self._try_lease(nxt))
        return Ack()

    def _fail(self, request: FailRequest, who: str) -> Message:
        return self._once(who, request.lease_id, lambda: self._record_fail(request, who))

    def _record_fail(self, request: FailRequest, who: str) -> Message:
        error = f"{request.error_type}: {request.message}"
        outcome = self.store.fail(
            request.lease_id, request.task_id, error, request.retryable, time.time_ns(), holder=who
        )
        if not outcome.ok:
            return self._refused(outcome, "lease_lost")
        self._publish(outcome)
        return Ack()

    def _job_for(self, job_id: str, who: str) -> dict[str, Any] | None:
        """The job, if ``who`` may see it: on a secure bus a client sees only the jobs it
        submitted (another's is as absent as a missing one); operators and bridges see all."""
        job = self.store.job(job_id)
        if job is None or not self.bus.config.secure or job["owner"] in (None, who):
            return job
        return None if Identity.parse(who).role == "client" else job

    def _status(self, request: StatusRequest, who: str) -> Message:
        job = self._job_for(request.job_id, who)
        if job is None:
            return ErrorReply(error="not_found", message=f"no job {request.job_id!r}")
        return JobStatus(
            job_id=job["id"],
            state=job["state"],
            part_name=job["part_name"],
            tasks=self.store.task_counts(job["id"]),
            error=job["error"],
            storage_error=self._storage.error,
            elapsed_s=(
                (time.time_ns() if job["state"] == "running" else job["updated_ns"])
                - job["created_ns"]
            )
            / 1e9,
        )

    def _result(self, request: StatusRequest, who: str) -> Message:
        job = self._job_for(request.job_id, who)
        if job is None:
            return ErrorReply(error="not_found", message=f"no job {request.job_id!r}")
        if job["state"] != "done":
            return ErrorReply(
                error="not_found",
                message=f"job {job['id']} is {job['state']}, no plan yet"
                + (f": {job['error']}" if job["error"] else ""),
            )
        plan = self.store.get_blob(job["result_sha"]) or b""
        executed = self.store.outputs(job["id"], "execute")
        report = self.store.get_blob(executed["execution"]) if executed else None
        return ResultReply(
            job_id=job["id"],
            plan_json=plan.decode(),
            execution_json=report.decode() if report else None,
        )

    def _cancel(self, request: CancelRequest, who: str) -> Message:
        if self._job_for(request.job_id, who) is None:
            return ErrorReply(error="not_found", message=f"no job {request.job_id!r}")
        outcome = self.store.cancel(request.job_id, time.time_ns())
        if not outcome.ok:
            return self._refused(outcome)
        self._publish(outcome)
        return Ack()

    def _dead_letters(self, _: bytes, _who: str) -> Message:
        return DeadLettersReply(
            dead=tuple(
                DeadLetter(
                    task_id=t.id,
                    job_id=t.job_id,
                    stage=t.stage,  # type: ignore[arg-type]
                    shard=t.shard,
                    attempts=t.attempts,
                    error=t.error or "",
                )
                for t in self.store.dead_letters()
            )
        )

    def _redrive(self, request: RedriveRequest, _who: str) -> Message:
        outcome = self.store.redrive(request.task_id, time.time_ns())
        if not outcome.ok:
            return self._refused(outcome)
        self._publish(outcome)
        return Ack()

    def _blob_put(self, data: bytes, _who: str) -> Message:
        return BlobPutReply(sha256=self.store.put_blob(data))

    def _blob_get(self, query: Any) -> None:
        sha, who = str(query.key_expr).rsplit("/", 2)[-2:]
        refusal = self._forbidden("blob", who)
        if refusal is not None:
            reply(query, refusal)
            return
        try:
            data = self.store.get_blob(sha)
        except Exception as exc:
            log.exception("blob %s failed", sha)
            reply(query, ErrorReply(error="internal", message=f"{type(exc).__name__}: {exc}"))
            return
        reply(
            query,
            data if data is not None else ErrorReply(error="not_found", message=f"no blob {sha}"),
        )

    def _tick(self) -> None:
        while not self._stop.wait(self.config.tick_s):
            try:
                expired = self.store.expire(time.time_ns())
                if expired.events:  # it wrote: the storage takes writes
                    self._storage.up()
                self._publish(expired)
                self._serve_waiters()
            except Exception as exc:  # keep ticking: a transient store error must not stop expiry
                if storage_fault(exc):
                    self._storage.down(exc)
                else:
                    log.exception("dispatcher tick failed")


def main(config: DispatcherConfig) -> int:
    """Run a dispatcher until SIGTERM or SIGINT."""
    from common.audit import AuditRecorder
    from common.signals import shutdown_event, wait_for_shutdown

    shutdown_event()  # handlers before serving: a SIGTERM once a client is answered must drain
    store = open_store(config.store or config.data_dir, policy=config.policy)
    recorder = AuditRecorder(config.audit_dir, "dispatcher") if config.audit_dir else None
    try:
        with open_bus(config.bus, recorder) as bus:
            dispatcher = Dispatcher(bus, store, config)
            dispatcher.start()
            wait_for_shutdown()
            dispatcher.stop()
    finally:
        store.close()
        if recorder is not None:
            recorder.close()
    return 0
