"""One job logic on two engines: each behaviour on SQLite and on a real PostgreSQL server, then
what only PostgreSQL allows: several stores (dispatchers) on one database at once."""

from __future__ import annotations

import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from services.dispatcher.retry import RetryPolicy
from services.dispatcher.store import Store, StoreError, TaskRow, open_store
from vantage.cluster import free_port

TTL = 10**9
PATCHES = 3
#: The facts and output blobs each stage reports (stand-ins: the DAG reads only these).
FACTS: dict[str, dict[str, Any]] = {"sample": {"method": "paper"}, "planar": {"patches": PATCHES}}
OUTPUTS = {"sample": ("sample",), "planar": ("planar",), "fov": ("patch", "views")}
STAGES = ("sample", "planar", "fov", "finish")


def _finish(store: Store, task: TaskRow, now_ns: int) -> bool:
    """Complete ``task`` with stand-in outputs; whether the store accepted it."""
    names = OUTPUTS.get(task.stage, ("plan",))
    outputs = {n: store.put_blob(f"{task.id}/{n}".encode()) for n in names}
    return store.complete(
        task.lease_id or "", task.id, outputs, FACTS.get(task.stage, {}), now_ns
    ).ok


def _submit(store: Store, key: str | None = None) -> str:
    base = {"request": store.put_blob(b"request"), "mesh": store.put_blob(b"mesh")}
    return store.submit(key, "part", base, now_ns=0)[0]


def test_a_job_runs_through_its_dag_to_done_and_a_key_names_one_job(
    store_location: str | Path,
) -> None:
    store = open_store(store_location)
    job = _submit(store, key="k1")
    assert store.submit("k1", "part", {}, now_ns=1)[:2] == (job, True)
    assert store.job_with_key("k1") == job
    for stage in STAGES:
        for _ in range(PATCHES if stage == "fov" else 1):
            task = store.lease(STAGES, "w", TTL, now_ns=2)
            assert task is not None and task.stage == stage and task.attempts == 1
            assert _finish(store, task, now_ns=3)
    assert store.lease(STAGES, "w", TTL, now_ns=4) is None
    finished = store.job(job)
    assert finished is not None and finished["state"] == "done"
    assert store.get_blob(finished["result_sha"]) == f"{job}:finish:0/plan".encode()
    assert store.task_counts(job) == {
        "sample": {"done": 1},
        "planar": {"done": 1},
        "fov": {"done": PATCHES},
        "finish": {"done": 1},
    }
    store.close()


def test_a_retryable_failure_backs_off_then_dead_letters_and_a_final_one_fails_the_job(
    store_location: str | Path,
) -> None:
    store = open_store(store_location, policy=RetryPolicy(max_attempts=2), seed=0)
    job = _submit(store)
    first = store.lease(("sample",), "w", TTL, now_ns=10)
    assert first is not None
    assert store.fail(first.lease_id or "", first.id, "flaky", True, now_ns=11).ok
    ready = store.next_ready_ns()
    assert ready is not None and ready > 11  # backed off
    assert store.lease(("sample",), "w", TTL, now_ns=ready - 1) is None
    second = store.lease(("sample",), "w", TTL, now_ns=ready)
    assert second is not None and second.attempts == 2
    assert store.fail(second.lease_id or "", second.id, "flaky", True, now_ns=ready + 1).ok
    assert [(t.id, t.attempts, t.error) for t in store.dead_letters()] == [(first.id, 2, "flaky")]
    assert store.job(job)["state"] == "failed"  # type: ignore[index]
    other = _submit(store)
    task = store.lease(("sample",), "w", TTL, now_ns=ready + 2)
    assert task is not None and task.job_id == other
    assert store.fail(task.lease_id or "", task.id, "bad mesh", False, now_ns=ready + 3).ok
    assert store.job(other)["error"] == "bad mesh"  # type: ignore[index]
    assert store.redrive(first.id, now_ns=ready + 4).ok
    assert store.job(job)["state"] == "running"  # type: ignore[index]


def test_heartbeats_hold_a_lease_and_a_departed_worker_gives_it_back_at_once(
    store_location: str | Path,
) -> None:
    store = open_store(store_location)
    _submit(store)
    task = store.lease(("sample",), "me/w", TTL, now_ns=0)
    assert task is not None and task.lease_id is not None
    assert store.heartbeat((task.lease_id,), "thief/w", TTL, now_ns=TTL // 2) == set()
    assert store.heartbeat((task.lease_id,), "me/w", TTL, now_ns=TTL // 2) == {task.lease_id}
    assert store.expire(now_ns=TTL).events == ()  # extended to 1.5 TTL
    refused = store.complete(task.lease_id, task.id, {}, {}, now_ns=TTL, holder="thief")
    assert not refused.ok and "not held by thief" in refused.reason
    released = store.release_worker("me/w", now_ns=TTL + 1)
    assert [e["kind"] for e in released.events] == ["requeued"]
    again = store.lease(("sample",), "me/w", TTL, now_ns=TTL + 1)  # no backoff
    assert again is not None and again.id == task.id and again.attempts == 2


def test_a_postgresql_store_that_cannot_connect_names_the_url_but_not_the_password() -> None:
    url = f"postgresql://queue:s3cret@127.0.0.1:{free_port()}/vantage"
    with pytest.raises(StoreError) as refused:
        open_store(url)
    message = str(refused.value)
    assert message.startswith(
        f"the job queue in postgresql://queue:***@127.0.0.1:{url.split(':')[3]}: cannot connect ("
    )
    assert "s3cret" not in message and "start the server" in message
    with pytest.raises(StoreError, match="not a store this dispatcher knows"):
        open_store("mysql://queue@127.0.0.1/vantage")


def _drain(store: Store, leased: Counter[str], done: list[str], jobs: int) -> None:
    """Lease and complete tasks of every stage until all ``jobs`` are done (or a minute is
    up: a join lost to a race would leave its job waiting for ever)."""
    deadline = time.monotonic() + 60
    while len(done) < jobs and time.monotonic() < deadline:
        task = store.lease(STAGES, f"w{threading.get_ident()}", 60 * TTL, now_ns=1)
        if task is None:
            threading.Event().wait(0.001)
            continue
        leased[task.id] += 1  # Counter updates are atomic enough under the GIL: one key each
        assert _finish(store, task, now_ns=2), task.id
        if task.stage == "finish":
            done.append(task.job_id)


def test_stores_on_one_database_lease_each_task_once_and_every_join_comes(
    pg_url: str,
) -> None:
    stores = [open_store(pg_url) for _ in range(4)]  # four dispatchers, two threads each
    jobs = [_submit(stores[i % 4], key=f"job-{i}") for i in range(30)]
    leased: Counter[str] = Counter()
    done: list[str] = []
    with ThreadPoolExecutor(8) as pool:
        running = [pool.submit(_drain, stores[i % 4], leased, done, len(jobs)) for i in range(8)]
        for future in running:
            future.result()
    assert sorted(done) == sorted(jobs)  # each job's finish ran once: no join lost or doubled
    assert len(leased) == len(jobs) * (3 + PATCHES)
    assert set(leased.values()) == {1}, [t for t, n in leased.items() if n > 1]
    for job in jobs:
        assert stores[0].job(job)["state"] == "done"  # type: ignore[index]
        assert {t.attempts for t in stores[1].tasks(job)} == {1}
    for store in stores:
        store.close()


def test_dispatchers_starting_together_and_racing_one_key_make_one_job(pg_url: str) -> None:
    with ThreadPoolExecutor(4) as pool:
        stores = list(pool.map(lambda _: open_store(pg_url), range(4)))  # one creates the tables
        for i in range(10):
            made = list(pool.map(_submit, stores, [f"same-{i}"] * len(stores)))
            assert len(set(made)) == 1, made
    assert stores[0].job_with_key("same-9") is not None
    for store in stores:
        store.close()
