"""The queue's SQLite store: leases, fencing, dead letters and redrive, on a real database."""

from __future__ import annotations

from pathlib import Path

from services.dispatcher.retry import RetryPolicy
from services.dispatcher.store import Store

TTL = 10**9


def _to_fov(store: Store, patches: int) -> str:
    """A job advanced to its fov shards (sample and planar done with stand-in blobs)."""
    base = {"request": store.put_blob(b"request"), "mesh": store.put_blob(b"mesh")}
    job, _, _ = store.submit(None, "part", base, now_ns=0)
    for stage, facts in (("sample", {"method": "paper"}), ("planar", {"patches": patches})):
        task = store.lease((stage,), "w", TTL, now_ns=1)
        assert task is not None and task.stage == stage
        sha = store.put_blob(stage.encode())
        assert store.complete(task.lease_id, task.id, {stage: sha}, facts, now_ns=2).ok
    return job


def test_redrive_of_a_dead_shard_revives_its_cancelled_siblings(tmp_path: Path) -> None:
    store = Store(tmp_path, policy=RetryPolicy(max_attempts=1))
    job = _to_fov(store, patches=3)
    task = store.lease(("fov",), "w", TTL, now_ns=3)
    assert task is not None
    assert store.fail(task.lease_id, task.id, "boom", retryable=True, now_ns=4).ok
    assert store.job(job)["state"] == "failed"
    assert store.task_counts(job)["fov"] == {"dead": 1, "cancelled": 2}
    assert store.redrive(task.id, now_ns=5).ok
    assert store.task_counts(job)["fov"] == {"pending": 3}
    for _ in range(3):
        shard = store.lease(("fov",), "w", TTL, now_ns=6)
        assert shard is not None
        outputs = {
            "patch": store.put_blob(b"p%d" % shard.shard),
            "views": store.put_blob(b"v%d" % shard.shard),
        }
        assert store.complete(shard.lease_id, shard.id, outputs, {}, now_ns=7).ok
    assert store.task_counts(job)["finish"] == {"pending": 1}  # the join came


def test_a_late_answer_is_refused_and_tasks_of_ended_jobs_never_run_again(
    tmp_path: Path,
) -> None:
    store = Store(tmp_path)
    job = _to_fov(store, patches=2)
    first = store.lease(("fov",), "slow", TTL, now_ns=10)
    assert first is not None
    store.expire(now_ns=10 + TTL)  # no heartbeat: the lease lapses
    late = store.complete(first.lease_id, first.id, {}, {}, now_ns=10 + TTL + 1)
    assert not late.ok and "no longer holds" in late.reason
    assert store.cancel(job, now_ns=11 + TTL).ok
    other = store.lease(("fov",), "w", TTL, now_ns=12 + 2 * TTL)
    assert other is None  # cancelled with its job, requeued never
    assert set(store.task_counts(job)["fov"]) == {"cancelled"}
