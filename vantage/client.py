"""A small Python client of the cluster: submit a part, follow its progress, fetch the plan.

with open_bus(BusConfig()) as bus:
    client = Client(bus)
    job = client.submit(part_source("ring", None), CameraModel.preset("paper")).job_id
    status = client.wait(job)
    plan_json = client.result(job)
"""

from __future__ import annotations

import base64
import contextlib
import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable

from common.bus import Bus
from common.camera import CameraModel
from common.errors import VantageError
from common.execution import ExecuteSettings
from common.identity import Role, sent_by
from common.models import PlanSettings
from common.wire import (
    Ack,
    CancelRequest,
    DeadLettersReply,
    Event,
    JobStatus,
    RedriveRequest,
    ResultReply,
    StatusRequest,
    SubmitReply,
    SubmitRequest,
    WireError,
    decode,
)
from core.parts import PartSource

__all__ = ["Client", "JobFailedError"]

#: Who publishes a job's events: its dispatcher, and the robot bridge executing it.
_SOURCES: tuple[Role, ...] = ("dispatcher", "bridge")


class JobFailedError(VantageError):
    """Raised when a job ends failed or cancelled; ``status`` holds why."""

    def __init__(self, status: JobStatus) -> None:
        self.status = status
        super().__init__(f"job {status.job_id} {status.state}: {status.error or 'no detail'}")


class Client:
    """Typed requests to a dispatcher over an open `Bus`."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.keys = bus.keys
        self._events: dict[str, queue.Queue[Event]] | None = None
        self._events_lock = threading.Lock()

    def _follow_events(self) -> dict[str, queue.Queue[Event]]:
        """Subscribe (once) to every event of the namespace, buffered per job, so that a job's
        first events are not missed between its submit and its wait."""
        with self._events_lock:
            if self._events is None:
                events: dict[str, queue.Queue[Event]] = defaultdict(queue.Queue)

                def receive(key: str, payload: bytes) -> None:
                    if self.bus.config.secure and not sent_by(key, self.keys.namespace, _SOURCES):
                        return  # the router lets no one else publish here; check anyway
                    with contextlib.suppress(WireError):  # not an event: nothing to show
                        event = decode(Event, payload)
                        if key.split("/")[-2] == event.job_id:  # not another job's, nor "*"
                            events[event.job_id].put(event)

                self.bus.subscribe(self.keys.events_of(), receive)
                self._events = events
            return self._events

    def submit(
        self,
        source: PartSource,
        camera: CameraModel,
        settings: PlanSettings | None = None,
        *,
        repair: bool = False,
        idempotency_key: str | None = None,
        execute: ExecuteSettings | None = None,
    ) -> SubmitReply:
        """Submit a part for planning (and, with ``execute``, for execution on the cell).

        The same idempotency key returns the same job.
        """
        self._follow_events()
        request = SubmitRequest(
            idempotency_key=idempotency_key,
            part_name=source.name,
            file_name=source.file_name,
            mesh_base64=base64.b64encode(source.data).decode(),
            units=source.units,
            camera=camera,
            settings=settings or PlanSettings(),
            repair=repair,
            execute=execute,
        )
        return self.bus.request(self.keys.submit, request, SubmitReply, timeout_s=60.0)

    def status(self, job_id: str) -> JobStatus:
        return self.bus.request(self.keys.status, StatusRequest(job_id=job_id), JobStatus)

    def result(self, job_id: str) -> str:
        """The plan JSON of a done job (raises `WireError` otherwise)."""
        return self.results(job_id).plan_json

    def results(self, job_id: str) -> ResultReply:
        """The plan and, if the job executed it, the execution report of a done job."""
        return self.bus.request(
            self.keys.result, StatusRequest(job_id=job_id), ResultReply, timeout_s=30.0
        )

    def cancel(self, job_id: str) -> None:
        self.bus.request(self.keys.cancel, CancelRequest(job_id=job_id), Ack)

    def dead_letters(self) -> DeadLettersReply:
        return self.bus.request(self.keys.dead_letters, b"", DeadLettersReply)

    def redrive(self, task_id: str) -> None:
        self.bus.request(self.keys.redrive, RedriveRequest(task_id=task_id), Ack)

    def wait(
        self,
        job_id: str,
        *,
        on_event: Callable[[Event], None] | None = None,
        timeout_s: float = 3600.0,
    ) -> JobStatus:
        """Follow a job's events until it ends; return its final status.

        Raises `JobFailedError` if it failed or was cancelled, `TimeoutError` after
        ``timeout_s``. Status is also polled, so a missed event never hangs the wait.
        """
        events = self._follow_events()[job_id]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self.status(job_id)
            if status.state != "running":
                break
            try:
                event = events.get(timeout=0.5)
                while True:
                    if on_event:
                        on_event(event)
                    event = events.get_nowait()
            except queue.Empty:
                pass
        else:
            raise TimeoutError(f"job {job_id} still running after {timeout_s:.0f} s")
        self._follow_events().pop(job_id, None)  # its story is over: free its buffer
        if status.state != "done":
            raise JobFailedError(status)
        return status
