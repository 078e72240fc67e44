"""The queue's store: leases, fencing, dead letters and redrive on real databases (SQLite and
PostgreSQL), then what only SQLite has: the integrity check and the data directory's lock."""

from __future__ import annotations

import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.dispatcher.retry import RetryPolicy
from services.dispatcher.store import AGED_NS, Store, StoreError

ROOT = Path(__file__).resolve().parents[3]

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


def test_redrive_of_a_dead_shard_revives_its_cancelled_siblings(
    store_location: str | Path,
) -> None:
    store = Store(store_location, policy=RetryPolicy(max_attempts=1))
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


def _job(store: Store, name: str, work: int, now_ns: int) -> str:
    """A submitted job of estimated ``work``, its sample task pending."""
    base = {
        "request": store.put_blob(name.encode()),
        "mesh": store.put_blob(b"mesh " + name.encode()),
    }
    return store.submit(None, name, base, now_ns=now_ns, work=work)[0]


def test_the_smallest_job_is_leased_first_and_an_aged_one_before_all(
    store_location: str | Path,
) -> None:
    """A small job is not queued behind large ones submitted before it; a job waiting longer
    than AGED_NS goes first whatever its size, so small ones cannot hold it back for ever."""
    store = Store(store_location)
    large = [_job(store, f"large-{i}", 10**6, now_ns=i) for i in range(3)]
    small = _job(store, "small", 10**3, now_ns=10)
    served = [store.lease(("sample",), "w", TTL, now_ns=20) for _ in range(2)]
    assert [t.job_id for t in served if t is not None] == [small, large[0]]
    late = AGED_NS + 30
    newer = _job(store, "newer-small", 10, now_ns=late - 1)
    aged = store.lease(("sample",), "w", TTL, now_ns=late)  # large-1 has waited AGED_NS
    assert aged is not None and aged.job_id == large[1]
    assert store.lease(("sample",), "w", TTL, now_ns=late).job_id == large[2]  # type: ignore[union-attr]
    assert store.lease(("sample",), "w", TTL, now_ns=late).job_id == newer  # type: ignore[union-attr]


def test_a_queue_made_before_jobs_had_work_and_owner_opens_and_gains_them(tmp_path: Path) -> None:
    import sqlite3

    from services.dispatcher.engines import SCHEMA

    old = SCHEMA.format(int="INTEGER", blob="BLOB").replace(
        ",\n    work INTEGER NOT NULL DEFAULT 0,\n    owner TEXT", ""
    )
    assert "work INTEGER" not in old and "owner" not in old
    tmp_path.mkdir(exist_ok=True)
    with sqlite3.connect(tmp_path / "queue.sqlite3") as db:
        db.executescript(old)
        db.execute(
            "INSERT INTO jobs (id, part_name, state, base_blobs, created_ns, updated_ns)"
            " VALUES ('j0', 'old', 'running', '{}', 0, 0)"
        )
    store = Store(tmp_path)
    try:
        assert (store.job("j0")["work"], store.job("j0")["owner"]) == (0, None)
        assert store.job(_job(store, "new", 42, now_ns=1))["work"] == 42
    finally:
        store.close()


def test_a_late_answer_is_refused_and_tasks_of_ended_jobs_never_run_again(
    store_location: str | Path,
) -> None:
    store = Store(store_location)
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


@pytest.fixture(scope="module")
def filled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The data directory of a closed store with 300 jobs and their blobs (7.6 MB), as a
    dispatcher leaves it."""
    data_dir = tmp_path_factory.mktemp("filled")
    store = Store(data_dir)
    rng = random.Random(0)
    for i in range(300):
        request, mesh = rng.randbytes(2_000), rng.randbytes(20_000)
        base = {"request": store.put_blob(request), "mesh": store.put_blob(mesh)}
        store.submit(None, "part", base, now_ns=i)
    store.close()
    return data_dir


@pytest.mark.slow
def test_a_damaged_copy_of_a_real_store_is_refused_naming_the_directory(
    filled: Path, tmp_path: Path
) -> None:
    original = filled / "queue.sqlite3"
    damaged = tmp_path / "copy"
    damaged.mkdir()
    shutil.copy(original, damaged / "queue.sqlite3")
    with (damaged / "queue.sqlite3").open("r+b") as f:
        f.seek(original.stat().st_size // 2)
        f.write(random.Random(1).randbytes(32 * 1024))  # 32 KB in the middle
    with pytest.raises(StoreError) as refused:
        Store(damaged)
    message = str(refused.value)
    assert message.startswith(
        f"the job queue in {damaged}: queue.sqlite3 is damaged (quick_check: "
    )
    assert "restore queue.sqlite3 from a backup" in message
    Store(filled).close()  # the undamaged original still opens


_HOLD = """
import sys
from services.dispatcher.store import Store
store = Store(sys.argv[1])
print("open", flush=True)
sys.stdin.read()
"""


def test_a_second_process_is_refused_the_directory_until_the_first_dies(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path)],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "open\n"
        with pytest.raises(StoreError) as refused:
            Store(tmp_path)
        assert str(refused.value) == (
            f"the job queue in {tmp_path}: another dispatcher (pid {holder.pid}) is using it; "
            "stop that one first or give the dispatcher another data directory"
        )
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    Store(tmp_path).close()  # the kernel dropped the dead holder's lock
    Store(tmp_path).close()  # and close() gives it back
