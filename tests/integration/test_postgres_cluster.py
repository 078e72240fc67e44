"""Two dispatchers on one PostgreSQL queue, with real processes on loopback: one request makes
one job (each query reaches one dispatcher), a parked lease is served whichever dispatcher made
the task, and SIGKILLing either dispatcher mid-job loses and doubles nothing."""

from __future__ import annotations

import threading
from collections import Counter

import psycopg
import pytest

from common.wire import LeaseReply, LeaseRequest, SubmitReply
from core.parts import part_source
from services.dispatcher.store import open_store
from tests.integration.conftest import FAST, in_process_plan, submit_request
from tests.services.dispatcher.postgres import pg_server, pg_url
from vantage.cluster import GroupSpec, LocalCluster

__all__ = ["pg_server", "pg_url"]  # the fixtures, for pytest


def test_several_dispatchers_are_named_apart_and_need_a_postgresql_store(tmp_path) -> None:
    dirs = {"data_dir": tmp_path / "queue", "robot_dir": tmp_path / "robot"}
    with pytest.raises(ValueError, match="need a shared PostgreSQL store"):
        GroupSpec(dispatchers=2, **dirs)
    url = "postgresql://q@127.0.0.1:5432/vantage"
    group = LocalCluster(GroupSpec(dispatchers=2, store=url, **dirs))
    for name in ("dispatcher-0", "dispatcher-1"):
        argv = group.children[name].argv
        assert argv[argv.index("--store") + 1] == url
    assert "dispatcher" not in group.children
    assert "--store" not in LocalCluster(GroupSpec(**dirs)).children["dispatcher"].argv


def test_two_dispatchers_answer_each_request_once_and_serve_a_parked_lease(
    pg_url: str, start_cluster
) -> None:
    h = start_cluster(segmenters=0, viewpoints=0, dispatchers=2, store=pg_url)
    request = submit_request(part_source("cylinder", None))
    jobs = [h.bus.request(h.bus.keys.submit, request, SubmitReply).job_id for _ in range(5)]
    with psycopg.connect(pg_url) as db:
        rows = db.execute("SELECT id FROM jobs").fetchall()
    assert sorted(r[0] for r in rows) == sorted(jobs)  # five jobs, not one per dispatcher
    leased = [
        h.bus.request(
            h.bus.keys.lease, LeaseRequest(worker_id="w", stages=("sample",)), LeaseReply
        ).task
        for _ in jobs
    ]
    assert sorted(t.job_id for t in leased if t is not None) == sorted(jobs)  # each once
    # a long poll parked while the queue is empty gets the task a later submit makes
    answers: list[LeaseReply] = []
    poll = threading.Thread(
        target=lambda: answers.append(
            h.bus.request(
                h.bus.keys.lease,
                LeaseRequest(worker_id="w", stages=("sample",), wait_ms=8000),
                LeaseReply,
                timeout_s=20,
            )
        )
    )
    poll.start()
    late = h.bus.request(h.bus.keys.submit, request, SubmitReply).job_id
    poll.join(timeout=30)
    assert answers and answers[0].task is not None and answers[0].task.job_id == late


def test_sigkill_of_either_dispatcher_on_postgresql_loses_no_job_and_doubles_no_task(
    pg_url: str, start_cluster
) -> None:
    h = start_cluster(
        segmenters=2,
        dispatchers=2,
        store=pg_url,
        lease_ttl_s=2.0,
        segmenter_args=("--task-delay-ms", "150"),
    )
    seeds = (0, 1, 2, 3)
    jobs = [h.submit("cylinder", FAST.model_copy(update={"seed": s})) for s in seeds]
    h.events.wait_for(lambda e: e.kind == "completed" and e.stage == "planar")
    h.cluster.kill("dispatcher-0")  # the supervisor restarts it; dispatcher-1 serves meanwhile
    _next_completed(h)
    h.cluster.kill("dispatcher-1")
    for job, seed in zip(jobs, seeds, strict=True):
        h.client.wait(job, timeout_s=150)
        assert h.client.result(job) == in_process_plan(
            "cylinder", FAST.model_copy(update={"seed": seed})
        )
    assert h.cluster.children["dispatcher-0"].restarts >= 1
    assert h.cluster.children["dispatcher-1"].restarts >= 1
    completed = Counter(
        (e.job_id, e.stage, e.shard) for e in h.events.seen if e.kind == "completed"
    )
    assert max(completed.values()) == 1  # no task's completion was accepted twice
    store = open_store(pg_url)
    try:
        for job in jobs:
            tasks = store.tasks(job)
            assert {t.state for t in tasks} == {"done"}
            assert all(t.attempts >= 1 for t in tasks)
    finally:
        store.close()


def _next_completed(h) -> None:  # type: ignore[no-untyped-def]
    """Wait until a task completes that had not when this was called: the group goes on."""
    known = {id(e) for e in h.events.seen}
    h.events.wait_for(lambda e: e.kind == "completed" and id(e) not in known, timeout_s=60)
