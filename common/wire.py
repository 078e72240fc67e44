"""Messages on the bus: pydantic v2 models, versioned (``v``), frozen, extra fields refused.

Every request and reply is one JSON object. A request a service cannot accept gets an
`ErrorReply` naming what is wrong; nothing else is affected. Lengths are metres unless a
field's name says otherwise; times are seconds (``_s``) or milliseconds (``_ms``).
"""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from common.camera import CameraModel
from common.errors import VantageError
from common.execution import ExecuteSettings
from common.models import PlanSettings

__all__ = [
    "INLINE_BLOB_BYTES",
    "MAX_MESSAGE_BYTES",
    "WIRE_VERSION",
    "Ack",
    "BlobPutReply",
    "CancelRequest",
    "CompleteRequest",
    "DeadLetter",
    "DeadLettersReply",
    "ErrorReply",
    "Event",
    "FailRequest",
    "Heartbeat",
    "HeartbeatReply",
    "JobStatus",
    "LeaseReply",
    "LeaseRequest",
    "RedriveRequest",
    "ResultReply",
    "Stage",
    "StatusRequest",
    "SubmitReply",
    "SubmitRequest",
    "TaskLease",
    "WireError",
    "decode",
]

WIRE_VERSION: Final = 1
#: Outputs up to this size travel inside the complete request instead of a blob put.
INLINE_BLOB_BYTES = 256 * 1024
#: Largest message a service accepts (mesh files travel inline in a submit, base64).
MAX_MESSAGE_BYTES = 64 * 1024 * 1024

Stage = Literal["sample", "planar", "fov", "cover", "finish", "execute"]


class Message(BaseModel):
    """Base of every wire message."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    v: Literal[1] = WIRE_VERSION

    def to_bytes(self) -> bytes:
        """The message as UTF-8 JSON."""
        return self.model_dump_json().encode()


class SubmitRequest(Message):
    """Plan a part. The mesh file travels inline, base64-encoded, with its format and units."""

    #: Same key, same job: a retried submit never creates a second job.
    idempotency_key: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    part_name: Annotated[str, Field(min_length=1, max_length=200)]
    #: The mesh file's base name; its extension gives the format (.stl, .obj, .ply).
    file_name: Annotated[
        str, Field(max_length=200, pattern=r"^[^/\\\x00]+\.(stl|obj|ply|STL|OBJ|PLY)$")
    ]
    mesh_base64: Annotated[str, Field(min_length=1)]
    units: Literal["mm", "cm", "m", "in"]
    camera: CameraModel
    settings: PlanSettings = PlanSettings()
    repair: bool = False
    #: Execute the plan on the inspection cell once it is made (needs a robot bridge).
    execute: ExecuteSettings | None = None


class SubmitReply(Message):
    job_id: str
    #: True when the idempotency key named an existing job.
    duplicate: bool = False


class LeaseRequest(Message):
    """A worker asks for one task of the given stages, waiting up to ``wait_ms``."""

    worker_id: Annotated[str, Field(min_length=1, max_length=200)]
    stages: tuple[Stage, ...]
    wait_ms: Annotated[int, Field(ge=0, le=60_000)] = 5_000


class TaskLease(Message):
    """A task handed to one worker until ``ttl_ms`` passes without a heartbeat."""

    lease_id: str
    task_id: str
    job_id: str
    stage: Stage
    shard: int
    attempt: int
    ttl_ms: int
    #: Blob hashes of the job request and of the stage inputs, by name.
    blobs: dict[str, str]


class LeaseReply(Message):
    task: TaskLease | None = None


class Heartbeat(Message):
    worker_id: str
    lease_ids: tuple[str, ...]


class HeartbeatReply(Message):
    """The dispatcher's answer to a heartbeat: the lease ids it no longer holds for this
    worker (the job was cancelled, the lease expired or was taken back), whose tasks the
    worker should stop at once."""

    lost: tuple[str, ...] = ()


class CompleteRequest(Message):
    """The result of a leased task: blob hashes by name plus small JSON facts."""

    lease_id: str
    task_id: str
    #: Output blob hashes by name, for blobs already put (large outputs).
    outputs: dict[str, str] = {}
    #: Small output blobs sent inline, base64 by name: saves a round trip per shard.
    inline: dict[str, str] = {}
    facts: dict[str, Any] = {}
    #: Ask for the worker's next task in the same round trip; the reply is then a
    #: `LeaseReply` (its task None when nothing is ready: then long-poll as usual).
    next: LeaseRequest | None = None


class FailRequest(Message):
    lease_id: str
    task_id: str
    error_type: str
    message: str
    retryable: bool


class StatusRequest(Message):
    job_id: str


class CancelRequest(Message):
    job_id: str


class RedriveRequest(Message):
    task_id: str


class JobStatus(Message):
    job_id: str
    state: Literal["running", "done", "failed", "cancelled"]
    part_name: str
    #: Tasks by stage and state, e.g. {"fov": {"done": 5, "pending": 3}}.
    tasks: dict[str, dict[str, int]]
    error: str | None = None
    #: Seconds since the submit: until now while running, until the job ended otherwise.
    elapsed_s: float | None = None
    #: Why the dispatcher cannot write its queue now (disk full, read-only, database down);
    #: the job waits, and resumes by itself when the storage is back.
    storage_error: str | None = None


class ResultReply(Message):
    job_id: str
    plan_json: str
    #: The execution report, when the job executed its plan.
    execution_json: str | None = None


class DeadLetter(Message):
    task_id: str
    job_id: str
    stage: Stage
    shard: int
    attempts: int
    error: str


class DeadLettersReply(Message):
    dead: tuple[DeadLetter, ...]


class Ack(Message):
    ok: Literal[True] = True


class BlobPutReply(Message):
    sha256: str


class Event(Message):
    """A state change, published on ``events/<job>``."""

    job_id: str
    kind: Literal[
        "submitted",
        "leased",
        "completed",
        "failed",
        "requeued",
        "dead",
        "job_done",
        "job_failed",
        "job_cancelled",
        "redriven",
        "refused",
        "progress",
        "captured",
    ]
    stage: Stage | None = None
    shard: int | None = None
    worker_id: str | None = None
    #: Shards done and in all, for the stage (progress bars).
    done: int | None = None
    total: int | None = None
    detail: str | None = None
    time_ns: int


class ErrorReply(Message):
    """A refused request: which kind of problem, and a message a user can act on."""

    error: Literal[
        "malformed",
        "too_large",
        "unknown_version",
        "not_found",
        "refused",
        "lease_lost",
        "internal",
        #: An idempotency key that already names a job submitted with a different request.
        "conflict",
        #: The sender's identity may not ask this of this namespace (a secure cluster).
        "forbidden",
        #: The dispatcher cannot write its queue now; nothing was recorded: retry later.
        "storage_unavailable",
        #: A job whose estimated work exceeds the dispatcher's admission limits.
        "over_limit",
    ]
    message: str


class WireError(VantageError):
    """Raised when bytes from the bus are not the message expected (kept as an `ErrorReply`)."""

    #: A refused or garbled exchange may go through on another attempt (a blob arrives late).
    retryable = True

    def __init__(self, reply: ErrorReply) -> None:
        self.reply = reply
        super().__init__(f"{reply.error}: {reply.message}")


def decode(model: type[Message], data: bytes) -> Any:
    """Validate ``data`` as ``model``; raise `WireError` with a specific reason otherwise."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(
            ErrorReply(
                error="too_large",
                message=f"{model.__name__}: {len(data)} bytes exceeds the limit of "
                f"{MAX_MESSAGE_BYTES}; send a smaller mesh (decimate it)",
            )
        )
    try:
        return model.model_validate_json(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        version = [e for e in errors if tuple(e["loc"]) == ("v",)]
        if version:
            raise WireError(
                ErrorReply(
                    error="unknown_version",
                    message=f"{model.__name__}: schema version {version[0].get('input')!r} is not "
                    f"supported; this service speaks v={WIRE_VERSION}",
                )
            ) from None
        problems = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or '(body)'}: {e['msg']}" for e in errors[:5]
        )
        raise WireError(
            ErrorReply(error="malformed", message=f"{model.__name__}: {problems}")
        ) from None
