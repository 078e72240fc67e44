"""A cancel stops the task in hand: the worker's task process is killed within a heartbeat,
so the worker is free for the next job long before the cancelled task could have finished."""

from __future__ import annotations

import time

from tests.integration.conftest import FAST, in_process_plan

#: The cylinder sampled this densely takes about a minute on one core (815 000 points).
HEAVY = FAST.model_copy(update={"points_per_fov": 40_000})


def test_a_cancel_frees_the_worker_of_a_running_task(start_cluster) -> None:
    h = start_cluster(segmenters=1)
    heavy = h.submit("cylinder", HEAVY)
    h.events.wait_for(lambda e: e.kind == "leased" and e.job_id == heavy, timeout_s=60)
    time.sleep(1.0)  # well inside the sampling
    cancelled_at = time.monotonic()
    h.client.cancel(heavy)
    light = h.submit("cylinder")
    h.events.wait_for(lambda e: e.kind == "leased" and e.job_id == light, timeout_s=60)
    freed_s = time.monotonic() - cancelled_at
    print(f"worker freed {freed_s:.2f} s after the cancel")
    assert freed_s < 10.0, f"the worker took {freed_s:.1f} s to take the next job"
    h.client.wait(light, timeout_s=120)
    assert h.client.result(light) == in_process_plan("cylinder")
    assert h.client.status(heavy).state == "cancelled"
    assert not [e for e in h.events.seen if e.job_id == heavy and e.kind == "completed"]


def test_sigterm_stops_a_long_task_after_the_drain_time(start_cluster) -> None:
    h = start_cluster(segmenters=1, segmenter_args=("--drain-s", "1"))
    heavy = h.submit("cylinder", HEAVY)
    h.events.wait_for(lambda e: e.kind == "leased" and e.job_id == heavy, timeout_s=60)
    process = h.cluster.children["segmenter-0"].process
    assert process is not None
    signalled = time.monotonic()
    process.terminate()
    assert process.wait(timeout=30) == 0  # the sampling alone takes about a minute
    print(f"segmenter exited {time.monotonic() - signalled:.2f} s after SIGTERM")
    requeued = h.events.wait_for(lambda e: e.kind == "requeued" and e.job_id == heavy)
    assert requeued.stage == "sample"  # handed back, for the restarted segmenter
    h.client.cancel(heavy)
