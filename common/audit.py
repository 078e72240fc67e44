"""The audit trail: every message a service sends or receives on the bus, recorded to MCAP.

One shared recorder sits in the bus's send and receive paths (`common.bus.Bus`), so queries
and replies are recorded too, not only publications. Each wire message type has a fixed topic
(``vantage.submit``, ``vantage.lease.reply``, ...), and its sent and received copies are on
distinct MCAP topics (``vantage.submit.sent``, ``vantage.submit.received``) so a viewer such as
Foxglove keeps them apart; `read_audit` gives the message's topic and the direction apart.
Job ids travel in the payloads. Payloads are
recorded byte for byte as they crossed the wire (JSON), under the pydantic model's JSON Schema.
A request and its reply share the MCAP sequence number, so they can be paired later. The robot
bridge's traffic (``robot/<cell>/<channel>``) goes to ``vantage.robot.<channel>``: commands,
acknowledgements and capture metadata under their models' schemas, images and camera poses as
`foxglove.CompressedImage` and `foxglove.FrameTransform`, so Foxglove shows them. Blob bytes
are recorded once per file, then referred to by SHA-256. A payload that is not a JSON object
(or is over the wire's size limit) is recorded as *rejected* on ``vantage.rejected``: its key,
size, SHA-256 and first 4 KiB, with the reason, so no input can make the trail unreadable.
Chunks are flushed at least every ``flush_s`` seconds and every ``flush_every`` messages, so a
SIGKILL loses at most that window.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import json
import os
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel

from common import execution, wire
from common.errors import VantageError
from common.identity import sender

__all__ = [
    "HEAD_BYTES",
    "REJECTED_TOPIC",
    "AuditRecord",
    "AuditRecorder",
    "read_audit",
    "recover",
    "topic_for",
]

Direction = Literal["sent", "received"]

#: Wire model of the request on each key (the last key segment, or its first for keyed ones).
_REQUESTS: dict[str, type[wire.Message]] = {
    "submit": wire.SubmitRequest,
    "lease": wire.LeaseRequest,
    "complete": wire.CompleteRequest,
    "fail": wire.FailRequest,
    "status": wire.StatusRequest,
    "cancel": wire.CancelRequest,
    "result": wire.StatusRequest,
    "redrive": wire.RedriveRequest,
    "heartbeat": wire.Heartbeat,
    "events": wire.Event,
}
#: Wire model of the reply on each key.
_REPLIES: dict[str, type[wire.Message]] = {
    "submit": wire.SubmitReply,
    "lease": wire.LeaseReply,
    "complete": wire.LeaseReply,
    "fail": wire.Ack,
    "heartbeat": wire.HeartbeatReply,
    "status": wire.JobStatus,
    "cancel": wire.Ack,
    "result": wire.ResultReply,
    "redrive": wire.Ack,
    "dead-letters": wire.DeadLettersReply,
    "blob-put": wire.BlobPutReply,
}
_BLOB_SCHEMA = {
    "title": "Blob",
    "type": "object",
    "properties": {
        "sha256": {"type": "string"},
        "size": {"type": "integer"},
        "data_hex": {"type": "string", "description": "present the first time"},
    },
    "required": ["sha256", "size"],
}


#: Requests that carry no body (an empty payload): recorded as ``{}`` under this schema.
_EMPTY_REQUESTS = {"dead-letters": "DeadLettersRequest"}
#: Topic of the payloads that did not parse as their key's message.
REJECTED_TOPIC = "vantage.rejected"
#: How many leading bytes of a rejected payload are kept.
HEAD_BYTES = 4096
_CAPTURED = {
    "key": {"type": "string"},
    "size": {"type": "integer", "description": "bytes of the whole payload"},
    "sha256": {"type": "string", "description": "of the whole payload"},
    "head": {"type": "string", "description": "the first bytes, as text or hex"},
    "head_encoding": {"enum": ["text", "hex"]},
}
_REJECTED_SCHEMA = {
    "title": "Rejected",
    "type": "object",
    "properties": {
        **_CAPTURED,
        "topic": {"type": "string", "description": "where it would have been recorded"},
        "expected": {"type": "string", "description": "the schema it failed to parse as"},
        "reason": {"type": "string"},
    },
    "required": ["key", "size", "sha256", "head", "head_encoding", "reason"],
}
_CAPTURED_SCHEMA = {"title": "Captured", "type": "object", "properties": _CAPTURED}


def _verb(key: str) -> str:
    """The operation a key names: ``vantage/<ns>/<verb>[/...]``."""
    parts = key.split("/")
    return parts[2] if len(parts) > 2 else key


#: Model of each robot channel's messages.
_ROBOT: dict[str, type[BaseModel]] = {
    "command": execution.RobotCommand,
    "ack": execution.RobotAck,
    "capture": execution.CaptureRecord,
}
#: Foxglove schema of the robot channels Foxglove displays.
_ROBOT_FOXGLOVE = {"image": "foxglove.CompressedImage", "tf": "foxglove.FrameTransform"}


def topic_for(key: str, payload: bytes, *, reply: bool) -> tuple[str, str, dict[str, Any]]:
    """Topic, schema name and JSON Schema for a payload crossing ``key``."""
    verb = _verb(key)
    if verb == "robot" and not reply:
        parts = key.split("/")  # vantage/<ns>/robot/<cell>/<channel>/<sender>
        channel = parts[4] if len(parts) > 4 else parts[-1]
        topic = f"vantage.robot.{channel}"
        if channel in _ROBOT:
            return topic, _ROBOT[channel].__name__, _schema(_ROBOT[channel])
        if channel in _ROBOT_FOXGLOVE:
            name = _ROBOT_FOXGLOVE[channel]
            return topic, name, _foxglove_schema(name)
        return topic, "Bytes", {"title": "Bytes"}
    if verb in ("blob", "blob-put") and not (reply and verb == "blob-put"):
        return "vantage.blob", "Blob", _BLOB_SCHEMA
    if reply and payload.startswith(b'{"v":1,"error"'):
        model: type[wire.Message] | None = wire.ErrorReply
        topic = "vantage.error"
    else:
        model = (_REPLIES if reply else _REQUESTS).get(verb)
        topic = f"vantage.{verb}" + (".reply" if reply else "")
    if model is None and not reply and verb in _EMPTY_REQUESTS:
        return topic, _EMPTY_REQUESTS[verb], {"title": _EMPTY_REQUESTS[verb], "type": "object"}
    if model is None:
        return topic, "Bytes", {"title": "Bytes"}
    if verb == "complete" and not payload.startswith(b'{"v":1,"task"'):
        model = wire.Ack  # a complete without "next" is answered with an Ack
    return topic, model.__name__, _schema(model)


def _parse(payload: bytes, *, limit: int | None = wire.MAX_MESSAGE_BYTES) -> dict[str, Any] | str:
    """``payload`` as a JSON object, or why it cannot be recorded as a JSON message (over
    ``limit`` bytes, when one is given: the reader gives none, since a recorded blob's hex is
    twice the blob's size)."""
    if limit is not None and len(payload) > limit:
        return f"over the {limit}-byte message limit"
    try:
        body = json.loads(payload)
    except ValueError as exc:  # UnicodeDecodeError included
        return f"not JSON ({exc})"
    if not isinstance(body, dict):
        return f"not a JSON object (a JSON {type(body).__name__})"
    return body


def _captured(key: str, payload: bytes) -> dict[str, Any]:
    """The key, size, SHA-256 and first `HEAD_BYTES` of a payload that is not recorded whole."""
    head = payload[:HEAD_BYTES]
    try:
        text, encoding = head.decode(), "text"
    except UnicodeDecodeError as exc:
        if len(payload) > HEAD_BYTES and exc.start >= len(head) - 3:  # the cap cut a character
            text, encoding = head[: exc.start].decode(), "text"
        else:
            text, encoding = head.hex(), "hex"
    sha = hashlib.sha256(payload).hexdigest()
    return {
        "key": key,
        "size": len(payload),
        "sha256": sha,
        "head": text,
        "head_encoding": encoding,
    }


def _as_recorded(
    key: str, payload: bytes, found: tuple[str, str, dict[str, Any]]
) -> tuple[str, str, dict[str, Any], bytes]:
    """Topic, schema and bytes to record: an empty request as ``{}``, a payload that does not
    parse as its schema as a `Rejected` record (one of a ``Bytes`` topic keeps its topic, as
    `Captured`), else as is."""
    topic, name, schema = found
    if not payload and name in _EMPTY_REQUESTS.values():
        return topic, name, schema, b"{}"
    parsed = _parse(payload)
    if not isinstance(parsed, str):
        return topic, name, schema, payload
    body = _captured(key, payload)
    if name == "Bytes":
        return topic, "Captured", _CAPTURED_SCHEMA, json.dumps(body).encode()
    body.update(topic=topic, expected=name, reason=parsed)
    return REJECTED_TOPIC, "Rejected", _REJECTED_SCHEMA, json.dumps(body).encode()


@functools.cache
def _schema(model: type[BaseModel]) -> dict[str, Any]:
    """A model's JSON Schema, computed once (it is asked for on every recorded message)."""
    return model.model_json_schema()


@functools.cache
def _foxglove_schema(name: str) -> dict[str, Any]:
    """An official Foxglove JSON Schema, as the scene export ships it."""
    from common.foxglove import foxglove_schema

    schema: dict[str, Any] = json.loads(foxglove_schema(name))
    return schema


def _software_version() -> str:
    from common.version import __version__

    return __version__


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            timeout=5,
            check=False,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class AuditRecorder:
    """Records one service's bus traffic to ``<directory>/<service>-<start>-<pid>[-<n>].mcap``.

    Files rotate when they pass ``rotate_bytes`` or ``rotate_s``; each file is complete in
    itself (its own schemas, channels, metadata and the bytes of the blobs it mentions).
    """

    def __init__(
        self,
        directory: str | Path,
        service: str,
        *,
        flush_s: float = 1.0,
        flush_every: int = 100,
        rotate_bytes: int = 256 * 1024 * 1024,
        rotate_s: float = 3600.0,
    ) -> None:
        self._directory = Path(directory)
        self._directory.mkdir(parents=True, exist_ok=True)
        self._service = service
        self._stamp = time.strftime("%Y%m%dT%H%M%S")
        self._meta = {
            "service": service,
            "host": socket.gethostname(),
            "pid": str(os.getpid()),
            "software": f"vantage {_software_version()}",
            "git_commit": _git_commit(),
            "started_ns": str(time.time_ns()),
        }
        self._rotate_bytes, self._rotate_s = rotate_bytes, rotate_s
        #: Whether the bus recorded authenticates senders (TLS and the router's access
        #: control), so the identity a key names is who sent it; the bus sets it.
        self.authenticated = False
        self._lock = threading.Lock()
        self._sequence = itertools.count(1)
        self._flush_every = flush_every
        self._closed = False
        self.paths: list[Path] = []
        self._open_file()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, args=(flush_s,), daemon=True)
        self._flusher.start()

    @property
    def path(self) -> Path:
        """The file being written."""
        return self.paths[-1]

    def _open_file(self) -> None:
        """Start a new file: header, metadata, and fresh schema/channel/blob tables."""
        from mcap.writer import CompressionType, Writer

        part = f"-{len(self.paths)}" if self.paths else ""
        path = self._directory / f"{self._service}-{self._stamp}-{os.getpid()}{part}.mcap"
        self.paths.append(path)
        self._file = open(path, "wb")  # noqa: SIM115 - closed on rotation or in close()
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        self._writer.start(profile="vantage", library=self._meta["software"])
        self._writer.add_metadata("vantage", {**self._meta, "file_index": str(len(self.paths) - 1)})
        self._opened = time.monotonic()
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str, str, str], int] = {}
        self._blobs: set[str] = set()
        self._pending = 0

    def _maybe_rotate(self) -> None:
        """Close the file and open the next once it is too big or too old (lock held)."""
        if (
            self._file.tell() >= self._rotate_bytes
            or time.monotonic() - self._opened >= self._rotate_s
        ):
            self._writer.finish()
            self._file.close()
            self._open_file()

    def next_sequence(self) -> int:
        """A fresh sequence number, to pair a request with its reply."""
        return next(self._sequence)

    def record(
        self,
        key: str,
        payload: bytes,
        direction: Direction,
        *,
        reply: bool = False,
        sequence: int | None = None,
        publish_time_ns: int | None = None,
    ) -> int:
        """Record one payload crossing ``key``; returns its sequence number."""
        found = topic_for(key, payload, reply=reply)
        if found[0] == "vantage.blob":
            topic, schema_name, schema = found
        else:
            topic, schema_name, schema, payload = _as_recorded(key, payload, found)
        seq = self.next_sequence() if sequence is None else sequence
        now = time.time_ns()
        with self._lock:
            if self._closed:
                return seq
            self._maybe_rotate()
            if topic == "vantage.blob":
                payload = self._blob_record(key, payload)
            channel = self._channel(topic, schema_name, schema, direction, sender(key))
            self._writer.add_message(
                channel,
                log_time=now,
                data=payload,
                publish_time=publish_time_ns or now,
                sequence=seq,
            )
            self._pending += 1
            if self._pending >= self._flush_every:
                self._flush()
        return seq

    def _blob_record(self, key: str, payload: bytes) -> bytes:
        sha = hashlib.sha256(payload).hexdigest()
        body: dict[str, Any] = {"sha256": sha, "size": len(payload), "key": key}
        if sha not in self._blobs:
            self._blobs.add(sha)
            body["data_hex"] = payload.hex()
        return json.dumps(body).encode()

    def _channel(
        self,
        topic: str,
        schema_name: str,
        schema: dict[str, Any],
        direction: Direction,
        identity: str,
    ) -> int:
        """The channel of one topic, direction, schema and identity (the key's sender chunk:
        who sent a request or an event, whom a reply answers)."""
        if schema_name not in self._schemas:
            self._schemas[schema_name] = self._writer.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
        ident = (topic, direction, schema_name, identity)  # a complete is answered two ways
        if ident not in self._channels:
            self._channels[ident] = self._writer.register_channel(
                topic=f"{topic}.{direction}",
                message_encoding="json",
                schema_id=self._schemas[schema_name],
                metadata={
                    "direction": direction,
                    "identity": identity,
                    "authenticated": str(self.authenticated).lower(),
                },
            )
        return self._channels[ident]

    def _flush(self) -> None:
        self._writer.flush()
        self._pending = 0

    def _flush_loop(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            with self._lock:
                if not self._closed and self._pending:
                    self._flush()

    def close(self) -> None:
        """Write the summary and index; the file is then a complete, seekable MCAP."""
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()


@dataclass(frozen=True)
class AuditRecord:
    """One recorded message, decoded."""

    file: str
    service: str
    #: The recording process (service, pid, start): with ``sequence``, pairs request and reply
    #: across rotated files.
    origin: str
    topic: str
    direction: str
    sequence: int
    log_time_ns: int
    payload: dict[str, Any]
    #: Who sent the request or event, or whom the reply answers: the identity its key names.
    identity: str = "?"
    #: Whether the router authenticated that identity (a secure cluster); else it is claimed.
    authenticated: bool = False

    @property
    def rejected(self) -> bool:
        """A payload that did not parse as its key's message (see `REJECTED_TOPIC`)."""
        return self.topic == REJECTED_TOPIC


def _scan(path: str | Path) -> Iterator[Any]:
    """Every record of an MCAP file in file order, CRCs checked; stops with `CutError` at a
    truncation (the writer was killed), raises ``ValueError`` on anything else wrong."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import CRCValidationError, StreamReader

    with open(path, "rb") as stream:
        reader = StreamReader(stream, validate_crcs=True, record_size_limit=None)
        try:
            yield from reader.records
        except (EOFError, EndOfFile) as exc:
            raise CutError("end of file inside a record") from exc
        except CRCValidationError as exc:
            raise ValueError(f"{path}: a CRC check failed: the file was altered ({exc})") from exc
        except (McapError, ValueError, struct.error) as exc:
            raise ValueError(
                f"{path}: not a valid audit log ({type(exc).__name__}: {exc})"
            ) from exc


class CutError(VantageError):
    """Raised when an audit file ends in the middle of a record (its writer was killed)."""


def read_audit(
    path: str | Path, *, allow_unfinished: bool = True
) -> tuple[dict[str, str], list[AuditRecord]]:
    """Read a recorder's file: its metadata and its messages in file order.

    A file whose writer was killed is read up to its last complete chunk (unless
    ``allow_unfinished`` is False). A corrupt or tampered file (bad CRC, bad record) raises
    ``ValueError`` naming the file. A message that is not a JSON object in a file whose CRCs
    match (an older recorder's rejected payload) is read as a rejected record.
    """
    from mcap.records import Channel, Message, Metadata

    meta: dict[str, str] = {}
    channels: dict[int, Any] = {}
    records: list[AuditRecord] = []
    try:
        for record in _scan(path):
            if isinstance(record, Metadata) and record.name == "vantage":
                meta = dict(record.metadata)
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                records.append(_decoded(path, meta, channels[record.channel_id], record))
    except CutError as cut:
        if not allow_unfinished:
            raise ValueError(
                f"{path}: unfinished (cut at {cut}); run vantage audit recover on it"
            ) from None
    return meta, records


def _decoded(path: str | Path, meta: dict[str, str], channel: Any, message: Any) -> AuditRecord:
    """One message as an `AuditRecord`; one that is not a JSON object as a rejected record."""
    direction = channel.metadata.get("direction", "?")
    topic = channel.topic.removesuffix(f".{direction}")
    payload = _parse(message.data, limit=None)
    if isinstance(payload, str):
        reason = f"{payload}, recorded whole by an older recorder"
        payload = {**_captured(topic, message.data), "topic": topic, "reason": reason}
        topic = REJECTED_TOPIC
    return AuditRecord(
        str(path),
        meta.get("service", "?"),
        ":".join(meta.get(k, "?") for k in ("service", "pid", "started_ns")),
        topic,
        direction,
        message.sequence,
        message.log_time,
        payload,
        channel.metadata.get("identity", "?"),
        channel.metadata.get("authenticated") == "true",
    )


def recover(source: str | Path, target: str | Path) -> int:
    """Rewrite an unfinished audit file (its writer was killed) as a complete, indexed MCAP.

    Everything up to the last complete chunk is kept. Returns the number of messages written.
    """
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    count = 0
    with open(target, "wb") as out:
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="vantage", library="vantage audit recover")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        with contextlib.suppress(CutError):
            for record in _scan(source):
                if isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Schema) and record.id not in schemas:
                    schemas[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel) and record.id not in channels:
                    channels[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schemas.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                elif isinstance(record, Message):
                    writer.add_message(
                        channels[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    count += 1
        writer.finish()
    return count
