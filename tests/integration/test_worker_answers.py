"""Workers keep what they computed: a dispatcher that stops answering for a while, or answers
with its own errors, costs no finished result, no attempt and no recompute."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import pytest

from common.bus import BusConfig, open_bus
from common.camera import CameraModel
from common.wire import TaskLease
from common.worker import TaskResult, Worker, WorkerConfig
from core.parts import part_source
from services.dispatcher.service import Dispatcher, DispatcherConfig
from services.dispatcher.store import Store
from tests.integration.conftest import FAST, Events, in_process_plan
from vantage.client import Client

pytestmark = [pytest.mark.cluster, pytest.mark.slow]

#: Longer than the worker's complete timeout (5 s), shorter than the lease TTL (30 s).
FREEZE_S = 9.0


def test_frozen_dispatcher_costs_no_finished_result(start_cluster) -> None:
    # a slow shard makes "running while the dispatcher freezes" certain
    h = start_cluster(segmenters=1, segmenter_args=("--task-delay-ms", "1500"))
    job = h.submit("cylinder")
    # the second shard: its inputs are cached, so it computes through the freeze and only
    # its complete meets the frozen dispatcher
    leased = h.events.wait_for(lambda e: e.kind == "leased" and e.stage == "fov" and e.shard == 1)
    time.sleep(0.5)  # the lease reached the worker: the shard is computing
    dispatcher = h.cluster.pid("dispatcher")
    os.kill(dispatcher, signal.SIGSTOP)
    try:
        time.sleep(FREEZE_S)  # the shard finishes meanwhile; its complete meets no reply
    finally:
        os.kill(dispatcher, signal.SIGCONT)
    h.client.wait(job, timeout_s=120)
    assert h.client.result(job) == in_process_plan("cylinder")
    h.events.wait_for(lambda e: e.kind == "job_done" and e.job_id == job)
    mine = [e for e in h.events.seen if e.job_id == job]
    leases = Counter((e.stage, e.shard) for e in mine if e.kind == "leased")
    assert leases[(leased.stage, leased.shard)] == 1
    assert set(leases.values()) == {1}, f"recomputed: {leases}"  # one attempt per task
    assert [e.kind for e in mine if e.kind in ("requeued", "failed", "dead")] == []
    assert h.cluster.children["dispatcher"].restarts == 0  # frozen, not restarted
    log = (h.cluster.spec.log_dir / "segmenter-0.log").read_text()
    assert "transport lost" in log and "under the same lease" in log


def _segment(task: TaskLease, fetch: Callable[[str], bytes]) -> TaskResult:
    from core.tasks import run_task

    return run_task(task.stage, task.shard, task.blobs, fetch)


def _read_only(store: Store, on: bool) -> None:
    """Make the dispatcher's database refuse writes at once, as a read-only disk does."""
    with store._lock:
        store._engine.db().execute(f"PRAGMA query_only = {'ON' if on else 'OFF'}")


def test_dispatcher_errors_are_retried_under_the_same_lease(start_cluster, tmp_path: Path) -> None:
    h = start_cluster(segmenters=0, viewpoints=0)  # the router; this test's queue is in-process
    bus_config = BusConfig(namespace="locked", connect=(h.cluster.spec.endpoint,))
    config = DispatcherConfig(bus=bus_config, data_dir=tmp_path / "locked")
    with ExitStack() as stack:
        store = Store(config.data_dir, policy=config.policy)
        stack.callback(store.close)
        dispatcher = Dispatcher(stack.enter_context(open_bus(bus_config)), store, config)
        dispatcher.start()
        stack.callback(dispatcher.stop)
        worker_config = WorkerConfig(bus_config, "segmenter", ("sample",), "w", task_delay_ms=1000)
        worker = Worker(stack.enter_context(open_bus(bus_config)), worker_config, _segment)
        thread = threading.Thread(target=worker.run)
        thread.start()
        stack.callback(thread.join)
        stack.callback(worker.stop)
        bus = stack.enter_context(open_bus(bus_config))
        client, events = Client(bus), Events(bus)
        job = client.submit(part_source("cylinder", None), CameraModel.preset("paper"), FAST)
        events.wait_for(lambda e: e.kind == "leased" and e.stage == "sample")
        _read_only(store, True)  # the store cannot write: the complete gets `internal`
        try:  # a few refused tries, well within the lease TTL (30 s)
            deadline = time.monotonic() + 15
            while worker.counts.dispatcher_errors < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
        finally:
            _read_only(store, False)
        events.wait_for(lambda e: e.kind == "completed" and e.stage == "sample", timeout_s=60)
        assert client.status(job.job_id).tasks["sample"] == {"done": 1}
    assert worker.counts.dispatcher_errors >= 2
    assert (worker.counts.tasks, worker.counts.task_errors) == (1, 0)  # computed once, no fail
    kinds = Counter(e.kind for e in events.seen if e.stage == "sample")
    assert kinds == {"leased": 1, "completed": 1}  # one attempt: no requeue, no second lease
