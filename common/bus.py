"""The Zenoh bus: session configuration, key expressions and request/reply helpers.

Only this module and the service adapters import ``zenoh``. Keys live under
``vantage/<namespace>/``; one namespace never sees another's jobs.
"""

from __future__ import annotations

import contextlib
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from common.errors import VantageError
from common.identity import ANONYMOUS
from common.wire import ErrorReply, Message, WireError

if TYPE_CHECKING:
    from common.audit import AuditRecorder

__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_SECURE_ENDPOINT",
    "Bus",
    "BusConfig",
    "BusError",
    "Keys",
    "NoReplyError",
    "NoRouterError",
    "TlsFiles",
    "open_bus",
    "reply",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: The local router's endpoint on a secure cluster (mutual TLS, `vantage certs`).
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"

M = TypeVar("M", bound=Message)


class NoReplyError(VantageError):
    """Raised when a request gets no reply in time (the service is down or unreachable)."""

    retryable = True

    def __init__(self, key: str, timeout_s: float, *, secure: bool = False) -> None:
        self.key = key
        self.timeout_s = timeout_s
        self.secure = secure
        denied = (
            " (or, on a secure cluster, the router's access control dropped a request this "
            "certificate may not make: check its role and namespace with vantage certs list)"
        )
        super().__init__(
            f"no reply on {key} within {timeout_s:.1f} s: is the service running?"
            + (denied if secure else "")
        )


class BusError(VantageError):
    """Raised when a session cannot be opened: a malformed endpoint or zenoh config file."""

    def __init__(self, what: str, detail: str) -> None:
        self.what = what
        self.detail = detail
        super().__init__(f"{what}: {detail}")


class NoRouterError(VantageError):
    """Raised when a client session reaches none of the routers it is to connect to."""

    retryable = True

    def __init__(self, endpoints: tuple[str, ...], detail: str) -> None:
        self.endpoints = endpoints
        self.detail = detail  # zenoh's words
        where = ", ".join(endpoints) or "the endpoints of the zenoh config"
        super().__init__(f"no Vantage router at {where}")


def _zenoh_detail(exc: Exception) -> str:
    """A zenoh error's own words, without the Rust source location or the JSON5 wrapper."""
    text = str(exc)
    quoted = re.search(r'msg: "(.*?)"', text)
    text = quoted.group(1) if quoted else text
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text).strip()


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one process's TLS identity: the cluster's CA, its certificate and key."""

    ca: Path
    cert: Path
    key: Path


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus."""

    namespace: str = "default"
    mode: Literal["client", "peer", "router"] = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    #: A zenoh JSON5 config file; when given, endpoints above are applied on top of it.
    config_file: Path | None = None
    #: The name this process sends under: its certificate's common name when ``tls`` is given.
    identity: str = ANONYMOUS
    #: Mutual TLS on every link (the endpoints are then ``tls/...``); None is plain TCP.
    tls: TlsFiles | None = None
    #: A router's zenoh ``access_control`` section (`common.acl`); None allows everything.
    access_control: dict[str, Any] | None = None

    @property
    def secure(self) -> bool:
        """Whether links are mutually authenticated, so a key's sender chunk can be trusted."""
        return self.tls is not None

    def zenoh_config(self) -> Any:
        """The zenoh.Config: explicit endpoints, multicast scouting off, gossip on."""
        import zenoh

        conf = zenoh.Config()
        if self.config_file:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as exc:
                raise BusError(f"zenoh config {self.config_file}", _zenoh_detail(exc)) from None
        try:
            self._endpoints(conf)
        except zenoh.ZError as exc:
            endpoints = ", ".join((*self.connect, *self.listen))
            raise BusError(f"endpoint {endpoints}", _zenoh_detail(exc)) from None
        return conf

    def _endpoints(self, conf: Any) -> None:
        """Set mode, scouting and endpoints on a zenoh.Config."""
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "true")
        if self.tls is not None:
            conf.insert_json5("transport/link/tls", json.dumps(self._tls_section(self.tls)))
            conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        if self.access_control is not None:
            conf.insert_json5("access_control", json.dumps(self.access_control))
        if self.connect and self.mode != "router":
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))

    def _tls_section(self, tls: TlsFiles) -> dict[str, Any]:
        """zenoh's ``transport/link/tls``: mutual TLS with the cluster's CA, this process's
        certificate both when it listens (a router) and when it connects."""
        for path in (tls.ca, tls.cert, tls.key):
            if not path.is_file():
                raise BusError("TLS", f"{path} does not exist (see vantage certs)")
        section: dict[str, Any] = {
            "root_ca_certificate": str(tls.ca),
            "enable_mtls": True,
            # a link ends when the peer's certificate expires, not whenever it next reconnects
            "close_link_on_expiration": True,
            "connect_certificate": str(tls.cert),
            "connect_private_key": str(tls.key),
        }
        if self.mode == "router" or self.listen:
            section |= {"listen_certificate": str(tls.cert), "listen_private_key": str(tls.key)}
        return section


class Keys:
    """Key expressions of one namespace, as one identity sends on them.

    Every key a process sends on ends in its identity (`common.identity`); a service serves
    the same verb for every sender (`served`) and reads who asked from the key's last chunk.
    """

    def __init__(self, namespace: str, identity: str = ANONYMOUS) -> None:
        for what, word in (("namespace", namespace), ("identity", identity)):
            if not word or any(c in word for c in "/*$#? "):
                raise VantageError(f"{what} {word!r} must be a plain word (no / * $ # ? space)")
        self.namespace = namespace
        self.identity = identity
        root = f"vantage/{namespace}"
        self.root = root
        self.submit = self._mine("submit")
        self.lease = self._mine("lease")
        self.heartbeat = self._mine("heartbeat")
        self.complete = self._mine("complete")
        self.fail = self._mine("fail")
        self.status = self._mine("status")
        self.cancel = self._mine("cancel")
        self.result = self._mine("result")
        self.dead_letters = self._mine("dead-letters")
        self.redrive = self._mine("redrive")
        self.blob_put = self._mine("blob-put")

    def _mine(self, verb: str) -> str:
        return f"{self.root}/{verb}/{self.identity}"

    def served(self, verb: str) -> str:
        """The key a service declares to answer ``verb`` from any sender."""
        return f"{self.root}/{verb}/*/*" if verb == "blob" else f"{self.root}/{verb}/*"

    def blob(self, sha: str) -> str:
        return f"{self.root}/blob/{sha}/{self.identity}"

    def events(self, job: str) -> str:
        """Where this identity publishes a job's events."""
        return f"{self.root}/events/{job}/{self.identity}"

    def events_of(self, job: str = "*") -> str:
        """A job's events (or every job's), whoever published them."""
        return f"{self.root}/events/{job}/*"

    def alive(self, stage: str, worker: str) -> str:
        return f"{self.root}/alive/{stage}/{self.identity}/{worker}"

    def robot(self, cell: str, channel: str) -> str:
        """Where this identity publishes a cell's robot traffic: command, ack, capture, image,
        tf (the bridge); stop, resume (operators, the dispatcher)."""
        return f"{self.root}/robot/{cell}/{channel}/{self.identity}"

    def robot_from(self, cell: str, channel: str = "*") -> str:
        """A cell's robot traffic on ``channel``, whoever published it."""
        return f"{self.root}/robot/{cell}/{channel}/*"


class Bus:
    """An open zenoh session with typed request/reply helpers; close it, or use ``with``."""

    def __init__(self, config: BusConfig, recorder: AuditRecorder | None = None) -> None:
        import zenoh

        self.config = config
        self.recorder = recorder
        if recorder is not None:
            recorder.authenticated = config.secure
        self.keys = Keys(config.namespace, config.identity)
        zenoh_config = config.zenoh_config()
        try:
            self._session = zenoh.open(zenoh_config)
        except zenoh.ZError as exc:
            if config.mode == "client":
                raise NoRouterError(config.connect, _zenoh_detail(exc)) from None
            raise BusError(f"{config.mode} session", _zenoh_detail(exc)) from None
        self._declared: list[Any] = []
        self._closed = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything this bus declared and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):  # closing goes on whatever one entity says
                entity.undeclare()
        self._session.close()

    def request_raw(self, key: str, payload: bytes, *, timeout_s: float) -> bytes:
        """Send a query and return the first reply's bytes.

        While no service answers (none is declared yet, or it is restarting) the query is
        repeated until ``timeout_s`` has passed; then `NoReplyError`.
        """
        deadline = time.monotonic() + timeout_s
        seq = self.recorder.record(key, payload, "sent") if self.recorder else 0
        while True:
            remaining = deadline - time.monotonic()
            for answer in self._session.get(key, payload=payload, timeout=max(remaining, 0.01)):
                sample, error = answer.ok, answer.err
                if sample is not None:
                    data = sample.payload.to_bytes()
                    if self.recorder:
                        self.recorder.record(key, data, "received", reply=True, sequence=seq)
                    return data
                # zenoh's own error, not a service's: a service was there but did not answer
                # in time ("Timeout"), a loss of the transport rather than a refusal
                assert error is not None  # a reply holds either a sample or an error
                raise NoReplyError(key, timeout_s, secure=self.config.secure)
            if time.monotonic() + 0.1 >= deadline:
                raise NoReplyError(key, timeout_s, secure=self.config.secure)
            time.sleep(0.1)

    def request(
        self, key: str, message: Message | bytes, reply_model: type[M], *, timeout_s: float = 10.0
    ) -> M:
        """Send ``message`` (or raw bytes) and validate the reply as ``reply_model``.

        Raises `WireError` with the service's `ErrorReply` when it refused the request.
        """
        payload = message if isinstance(message, bytes) else message.to_bytes()
        data = self.request_raw(key, payload, timeout_s=timeout_s)
        try:
            body = json.loads(data)
        except ValueError:
            body = None
        if isinstance(body, dict) and "error" in body and "message" in body:
            raise WireError(ErrorReply.model_validate(body))
        return reply_model.model_validate_json(data)

    def put(self, key: str, payload: bytes) -> None:
        """Publish bytes on ``key``."""
        if self.recorder:
            self.recorder.record(key, payload, "sent")
        self._session.put(key, payload)

    def serve(self, key: str, handler: Callable[[Any], None], *, complete: bool = True) -> None:
        """Declare a queryable; ``handler`` gets each query and may keep it to reply later.

        ``complete``: it answers every query on ``key`` by itself, so a query (zenoh's default
        target, BEST_MATCHING) goes to one such queryable, not to each of several dispatchers.
        """
        recorder = self.recorder
        if recorder is not None:
            inner = handler

            def handler(query: Any) -> None:
                inner(_RecordedQuery(query, recorder))

        self._declared.append(self._session.declare_queryable(key, handler, complete=complete))

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> Callable[[], None]:
        """Call ``callback(key, payload)`` for every sample published on ``key``.

        Returns a function that ends the subscription (it also ends when the bus closes).
        """
        recorder = self.recorder

        def receive(sample: Any) -> None:
            key_expr, data = str(sample.key_expr), sample.payload.to_bytes()
            if recorder is not None:
                recorder.record(key_expr, data, "received")
            callback(key_expr, data)

        subscriber = self._session.declare_subscriber(key, receive)
        self._declared.append(subscriber)

        def end() -> None:
            if subscriber in self._declared:
                self._declared.remove(subscriber)
                subscriber.undeclare()

        return end

    def on_departure(self, key: str, callback: Callable[[str], None]) -> None:
        """Call ``callback(token_key)`` when a liveliness token under ``key`` disappears
        (its process closed its session or died)."""
        import zenoh

        def sample(s: Any) -> None:
            if s.kind == zenoh.SampleKind.DELETE:
                callback(str(s.key_expr))

        self._declared.append(self._session.liveliness().declare_subscriber(key, sample))

    def liveliness_token(self, key: str) -> None:
        """Declare a liveliness token, dropped when this process dies."""
        self._declared.append(self._session.liveliness().declare_token(key))


def open_bus(config: BusConfig, recorder: AuditRecorder | None = None) -> Bus:
    """Open a session on the bus; use as ``with open_bus(cfg) as bus:``. With a ``recorder``,
    every message sent or received goes to the audit trail."""
    return Bus(config, recorder)


class _RecordedQuery:
    """A received query whose payload was recorded; its reply is recorded under the same
    sequence number, so the two can be paired in the audit trail."""

    def __init__(self, query: Any, recorder: AuditRecorder) -> None:
        self._query = query
        self._recorder = recorder
        self.key_expr = query.key_expr
        self.payload = query.payload
        data = query.payload.to_bytes() if query.payload is not None else b""
        self._sequence = recorder.record(str(query.key_expr), data, "received")

    def reply(self, key_expr: Any, data: bytes) -> None:
        self._recorder.record(str(self.key_expr), data, "sent", reply=True, sequence=self._sequence)
        self._query.reply(key_expr, data)

    def drop(self) -> None:
        self._query.drop()


def reply(query: Any, payload: bytes | Message) -> None:
    """Answer a zenoh query once and release it."""
    data = payload.to_bytes() if isinstance(payload, Message) else payload
    query.reply(query.key_expr, data)
    query.drop()
