"""Real clusters on loopback for the integration tests: router, dispatcher and worker processes
on a free 127.0.0.1 port, multicast scouting off, a fresh SQLite queue per test."""

from __future__ import annotations

import base64
import queue
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.bus import Bus, open_bus
from common.camera import CameraModel
from common.models import PlanSettings
from common.version import __version__
from common.wire import Event, SubmitRequest, decode
from core.parts import PartSource, load_source, part_source
from core.pipeline import plan_part
from vantage.client import Client
from vantage.cluster import GroupSpec, LocalCluster, free_port

#: Small enough to plan in about a second, with several planar patches (fov shards).
FAST = PlanSettings(points_per_fov=40, verify_points_per_mm2=4)


class Events:
    """Every event of a namespace, in arrival order, for synchronising on state changes."""

    def __init__(self, bus: Bus) -> None:
        self.seen: list[Event] = []
        self._queue: queue.Queue[Event] = queue.Queue()
        bus.subscribe(bus.keys.events_of(), lambda _, data: self._queue.put(decode(Event, data)))

    def wait_for(self, predicate, timeout_s: float = 60.0) -> Event:  # type: ignore[no-untyped-def]
        """Block until an event matching ``predicate`` arrives (or was seen); fail on timeout."""
        for event in self.seen:
            if predicate(event):
                return event
        while True:
            try:
                event = self._queue.get(timeout=timeout_s)
            except queue.Empty:
                pytest.fail(f"no matching event within {timeout_s} s; seen {len(self.seen)}")
            self.seen.append(event)
            if predicate(event):
                return event


class Harness:
    """A running cluster with a client bus connected to it."""

    def __init__(self, cluster: LocalCluster, bus: Bus) -> None:
        self.cluster, self.bus = cluster, bus
        self.client = Client(bus)
        self.events = Events(bus)

    def submit(
        self, part: str = "cylinder", settings: PlanSettings = FAST, key: str | None = None
    ) -> str:
        return self.client.submit(
            part_source(part, None), CameraModel.preset("paper"), settings, idempotency_key=key
        ).job_id

    def spawn_worker(self, kind: str, worker_id: str, *extra: str) -> subprocess.Popen[bytes]:
        """Start one more worker process outside the supervised group."""
        spec = self.cluster.spec
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vantage.cli",
                "worker",
                kind,
                "--connect",
                spec.endpoint,
                "--namespace",
                spec.namespace,
                "--worker-id",
                worker_id,
                *(["--secure", str(spec.secure)] if spec.secure else []),
                *extra,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )


@pytest.fixture
def start_cluster(tmp_path: Path) -> Iterator:  # type: ignore[type-arg]
    """Start a cluster: ``start_cluster(segmenters=..., ...)`` returns a `Harness`."""
    started: list[tuple[LocalCluster, Bus]] = []

    def start(**spec: object) -> Harness:
        spec.setdefault("bridges", 0)  # a robot bridge only where a test executes plans
        port = free_port()
        spec.setdefault("robot_dir", tmp_path / f"robot-{port}")
        cluster = LocalCluster(
            GroupSpec(
                port=port,
                data_dir=tmp_path / f"queue-{port}",
                log_dir=tmp_path / f"logs-{port}",
                **spec,
            )
        )  # type: ignore[arg-type]
        cluster.start()
        bus = open_bus(cluster.bus_config("client"))
        started.append((cluster, bus))
        return Harness(cluster, bus)

    yield start
    for cluster, bus in started:
        bus.close()
        cluster.stop()


def in_process_plan(part: str = "cylinder", settings: PlanSettings = FAST) -> str:
    """The plan `vantage plan` makes for the same input: the reference for the cluster's."""
    mesh = load_source(part_source(part, None))
    run = plan_part(mesh, CameraModel.preset("paper"), settings, software=f"vantage {__version__}")
    return run.plan.to_json()


def submit_request(source: PartSource, **overrides: object) -> SubmitRequest:
    """A valid submit of ``source``, with fields overridden."""
    fields = dict(
        part_name=source.name,
        file_name=source.file_name,
        mesh_base64=base64.b64encode(source.data).decode(),
        units=source.units,
        camera=CameraModel.preset("paper"),
        settings=FAST,
    )
    fields.update(overrides)
    return SubmitRequest(**fields)  # type: ignore[arg-type]
