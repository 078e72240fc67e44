"""The audit trail: every message a service sends or receives on the bus, recorded to MCAP.

One shared recorder sits in the bus's send and receive paths (`common.bus.Bus`), so queries
and replies are recorded too, not only publications. Each wire message type has a fixed topic
(``vantage.submit``, ``vantage.lease.reply``, ...); job ids travel in the payloads. Payloads are
recorded byte for byte as they crossed the wire (JSON), under the pydantic model's JSON Schema.
A request and its reply share the MCAP sequence number, so they can be paired later. Blob bytes
are recorded once per file, then referred to by SHA-256. Chunks are flushed at least every
``flush_s`` seconds and every ``flush_every`` messages, so a SIGKILL loses at most that window.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import socket
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from common import wire

__all__ = ["AuditRecord", "AuditRecorder", "read_audit", "topic_for"]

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


def _verb(key: str) -> str:
    """The operation a key names: ``vantage/<ns>/<verb>[/...]``."""
    parts = key.split("/")
    return parts[2] if len(parts) > 2 else key


def topic_for(key: str, payload: bytes, *, reply: bool) -> tuple[str, str, dict[str, Any]]:
    """Topic, schema name and JSON Schema for a payload crossing ``key``."""
    verb = _verb(key)
    if verb in ("blob", "blob-put") and not (reply and verb == "blob-put"):
        return "vantage.blob", "Blob", _BLOB_SCHEMA
    if reply and payload.startswith(b'{"v":1,"error"'):
        model: type[wire.Message] | None = wire.ErrorReply
        topic = "vantage.error"
    else:
        model = (_REPLIES if reply else _REQUESTS).get(verb)
        topic = f"vantage.{verb}" + (".reply" if reply else "")
    if model is None:
        return topic, "Bytes", {"title": "Bytes"}
    return topic, model.__name__, model.model_json_schema()


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("vantage")
    except PackageNotFoundError:
        return "0.0.0"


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
    """Records one service's bus traffic to ``<directory>/<service>-<start>-<pid>.mcap``."""

    def __init__(
        self, directory: str | Path, service: str, *, flush_s: float = 1.0, flush_every: int = 100
    ) -> None:
        from mcap.writer import CompressionType, Writer

        __version__ = _software_version()
        stamp = time.strftime("%Y%m%dT%H%M%S")
        self.path = Path(directory) / f"{service}-{stamp}-{os.getpid()}.mcap"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        self._writer.start(profile="vantage", library=f"vantage {__version__}")
        self._writer.add_metadata(
            "vantage",
            {
                "service": service,
                "host": socket.gethostname(),
                "pid": str(os.getpid()),
                "software": f"vantage {__version__}",
                "git_commit": _git_commit(),
                "started_ns": str(time.time_ns()),
            },
        )
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._blobs: set[str] = set()
        self._lock = threading.Lock()
        self._sequence = itertools.count(1)
        self._pending = 0
        self._flush_every = flush_every
        self._closed = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, args=(flush_s,), daemon=True)
        self._flusher.start()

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
        topic, schema_name, schema = topic_for(key, payload, reply=reply)
        if topic == "vantage.blob":
            payload = self._blob_record(key, payload)
        seq = self.next_sequence() if sequence is None else sequence
        now = time.time_ns()
        with self._lock:
            if self._closed:
                return seq
            channel = self._channel(topic, schema_name, schema, direction, key)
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
        self, topic: str, schema_name: str, schema: dict[str, Any], direction: Direction, key: str
    ) -> int:
        if schema_name not in self._schemas:
            self._schemas[schema_name] = self._writer.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
        ident = (topic, direction)
        if ident not in self._channels:
            self._channels[ident] = self._writer.register_channel(
                topic=topic,
                message_encoding="json",
                schema_id=self._schemas[schema_name],
                metadata={"direction": direction},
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
    topic: str
    direction: str
    sequence: int
    log_time_ns: int
    payload: dict[str, Any]


def read_audit(path: str | Path) -> tuple[dict[str, str], list[AuditRecord]]:
    """Read a recorder's file: its metadata and its messages in file order.

    An unfinished file (the writer was killed) is read up to its last complete record, with a
    non-seeking reader. A corrupt or tampered file raises ``ValueError`` naming the file.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    path = Path(path)
    records: list[AuditRecord] = []
    meta: dict[str, str] = {}
    try:
        with open(path, "rb") as stream:
            reader = NonSeekingReader(stream, validate_crcs=True, record_size_limit=None)
            for item in reader.iter_metadata():
                if item.name == "vantage":
                    meta = dict(item.metadata)
        with open(path, "rb") as stream:
            reader = NonSeekingReader(stream, validate_crcs=True, record_size_limit=None)
            for _, channel, message in reader.iter_messages(log_time_order=False):
                records.append(
                    AuditRecord(
                        str(path),
                        meta.get("service", "?"),
                        channel.topic,
                        channel.metadata.get("direction", "?"),
                        message.sequence,
                        message.log_time,
                        json.loads(message.data),
                    )
                )
    except (McapError, ValueError, EOFError, OSError) as exc:
        if records and isinstance(exc, EOFError | McapError) and "truncated" in str(exc).lower():
            return meta, records
        raise ValueError(f"{path}: not a valid audit log ({type(exc).__name__}: {exc})") from exc
    return meta, records
