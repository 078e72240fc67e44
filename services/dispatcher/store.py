"""Durable state of the job queue: jobs, tasks, leases and blobs, in SQLite (WAL) in a data
directory or in PostgreSQL at a URL (`services.dispatcher.engines`), with one job logic for both.

Every method is one transaction, so a dispatcher killed at any point restarts into a state
where each task is pending, leased (until its lease expires), done, failed or dead — never half
of two. Durability contract: a method that changes state returns only after its commit is on
stable storage — SQLite with ``synchronous=FULL`` (the WAL is fsync'd at every commit),
PostgreSQL with ``synchronous_commit=on`` (its default: the commit's WAL is flushed before it
returns) — so whatever the dispatcher acknowledges after it (submit, complete, cancel, …)
survives an OS crash or power loss. A SQLite store owns its data directory
(`sqlite_file.lock_directory`) and refuses a damaged database at start; a PostgreSQL database is
shared by several dispatchers on purpose. Between them, a transaction locks the job it changes
before that job's tasks (``FOR UPDATE``, always in that order, so none deadlock), and a lease
takes the oldest ready task no other transaction holds (``FOR UPDATE SKIP LOCKED``): no task is
handed out twice. Time comes in as ``now_ns`` so that tests can drive it. The job DAG (which
task follows which) lives in `services.dispatcher.dag`; this module only stores and fences.
"""

from __future__ import annotations

import hashlib
import json
import random
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.dispatcher import dag
from services.dispatcher.engines import Cursor, Db, SqliteEngine, open_engine
from services.dispatcher.retry import RetryPolicy
from services.dispatcher.sqlite_file import StoreError

__all__ = ["Outcome", "Store", "StoreError", "TaskRow", "open_store"]

#: A job waiting this long is leased before younger ones whatever its size (ns): the bound on
#: how long a stream of small jobs can hold a large one back.
AGED_NS = 300 * 10**9


@dataclass(frozen=True)
class TaskRow:
    """One task as stored."""

    id: str
    job_id: str
    stage: str
    shard: int
    state: str
    attempts: int
    lease_id: str | None
    lease_expires_ns: int | None
    worker: str | None
    inputs: dict[str, str]
    error: str | None


@dataclass(frozen=True)
class Outcome:
    """What a state change did: accepted or refused (with why), and the events it caused."""

    ok: bool
    reason: str = ""
    events: tuple[dict[str, Any], ...] = ()
    new_tasks: int = 0


def open_store(
    location: str | Path, *, policy: RetryPolicy | None = None, seed: int | None = None
) -> Store:
    """The queue at ``location``: a data directory (SQLite, one dispatcher on one host) or a
    ``postgresql://USER@HOST:PORT/DB`` URL (PostgreSQL, shared by several dispatchers)."""
    return Store(location, policy=policy, seed=seed)


class Store:
    """The queue's tables: in one SQLite file under ``data_dir``, or in the PostgreSQL
    database a ``postgresql://`` URL names (`open_store`); thread-safe."""

    def __init__(
        self, data_dir: str | Path, *, policy: RetryPolicy | None = None, seed: int | None = None
    ) -> None:
        self._engine = open_engine(data_dir)
        #: The SQLite file (None on PostgreSQL); `location` names either, password left out.
        self.path = self._engine.path if isinstance(self._engine, SqliteEngine) else None
        self.location = self._engine.location
        self.policy = policy or RetryPolicy()
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._for_update = self._engine.for_update

    def _read(self, sql: str, params: tuple[Any, ...] = ()) -> Cursor:
        """One statement on its own (a read, or a single idempotent write)."""
        return self._engine.db().execute(sql, params)

    def close(self) -> None:
        """Close the database (SQLite: then give up the data directory to the next dispatcher)."""
        with self._lock:
            self._engine.close()

    # -- blobs -------------------------------------------------------------------------------

    def put_blob(self, data: bytes) -> str:
        """Store bytes under their SHA-256; storing the same bytes twice is a no-op."""
        sha = hashlib.sha256(data).hexdigest()
        with self._lock:
            self._read(
                "INSERT INTO blobs (sha, data) VALUES (?, ?) ON CONFLICT DO NOTHING", (sha, data)
            )
        return sha

    def get_blob(self, sha: str) -> bytes | None:
        with self._lock:
            row = self._read("SELECT data FROM blobs WHERE sha = ?", (sha,)).fetchone()
        return bytes(row["data"]) if row else None

    # -- jobs --------------------------------------------------------------------------------

    def submit(
        self,
        idem_key: str | None,
        part_name: str,
        base_blobs: dict[str, str],
        now_ns: int,
        work: int = 0,
        owner: str | None = None,
    ) -> tuple[str, bool, Outcome]:
        """Create a job of estimated ``work`` (sample points; it orders leasing), submitted by
        ``owner``, and its first task; the same idempotency key returns the same job."""
        with self._lock, self._engine.transaction() as db:
            if idem_key is not None:
                row = db.execute("SELECT id FROM jobs WHERE idem_key = ?", (idem_key,)).fetchone()
                if row:
                    return row["id"], True, Outcome(True)
            job_id = uuid.uuid4().hex[:16]
            added = db.execute(
                "INSERT INTO jobs (id, idem_key, part_name, state, base_blobs, created_ns,"
                " updated_ns, work, owner) VALUES (?, ?, ?, 'running', ?, ?, ?, ?, ?)"
                " ON CONFLICT DO NOTHING",
                (job_id, idem_key, part_name, json.dumps(base_blobs), now_ns, now_ns, work, owner),
            )
            if added.rowcount == 0:  # another dispatcher's submit with this key came first
                row = db.execute("SELECT id FROM jobs WHERE idem_key = ?", (idem_key,)).fetchone()
                return row["id"], True, Outcome(True)
            for stage, shard, inputs in dag.first_tasks(base_blobs):
                self._insert_task(db, job_id, stage, shard, inputs)
            event = {"job_id": job_id, "kind": "submitted", "detail": part_name}
            return job_id, False, Outcome(True, events=(event,), new_tasks=1)

    def job_with_key(self, idem_key: str) -> str | None:
        """The job an idempotency key already names, if any."""
        with self._lock:
            row = self._read("SELECT id FROM jobs WHERE idem_key = ?", (idem_key,)).fetchone()
        return None if row is None else str(row["id"])

    def running_work(self) -> int:
        """The estimated work (sample points) of every running job together."""
        with self._lock, self._engine.transaction() as db:
            row = db.execute(
                "SELECT COALESCE(SUM(work), 0) AS w FROM jobs WHERE state = 'running'"
            ).fetchone()
            return int(row["w"])

    def job(self, job_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._read("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return dict(row) if row else None

    def task_counts(self, job_id: str) -> dict[str, dict[str, int]]:
        """Tasks of a job by stage and state."""
        with self._lock:
            rows = self._read(
                "SELECT stage, state, COUNT(*) AS n FROM tasks WHERE job_id = ?"
                " GROUP BY stage, state",
                (job_id,),
            ).fetchall()
        counts: dict[str, dict[str, int]] = {}
        for r in rows:
            counts.setdefault(r["stage"], {})[r["state"]] = r["n"]
        return counts

    def tasks(self, job_id: str) -> list[TaskRow]:
        with self._lock:
            rows = self._read(
                "SELECT * FROM tasks WHERE job_id = ? ORDER BY seq", (job_id,)
            ).fetchall()
        return [_row(r) for r in rows]

    def outputs(self, job_id: str, stage: str, shard: int = 0) -> dict[str, str] | None:
        """The output blobs of a done task, or None if it is not done (or does not exist)."""
        with self._lock:
            row = self._read(
                "SELECT outputs FROM tasks WHERE job_id = ? AND stage = ? AND shard = ?"
                " AND state = 'done'",
                (job_id, stage, shard),
            ).fetchone()
        return None if row is None else dict(json.loads(row["outputs"]))

    def cancel(self, job_id: str, now_ns: int) -> Outcome:
        """Cancel a running job: its pending tasks never run, its leased ones are refused."""
        with self._lock, self._engine.transaction() as db:
            job = self._lock_job(db, job_id)
            if job is None:
                return Outcome(False, f"no job {job_id!r}")
            if job["state"] != "running":
                return Outcome(False, f"job {job_id} is already {job['state']}")
            db.execute(
                "UPDATE jobs SET state = 'cancelled', updated_ns = ? WHERE id = ?", (now_ns, job_id)
            )
            db.execute(
                "UPDATE tasks SET state = 'cancelled', lease_id = NULL WHERE job_id = ?"
                " AND state IN ('pending', 'leased')",
                (job_id,),
            )
            return Outcome(True, events=({"job_id": job_id, "kind": "job_cancelled"},))

    # -- leases ------------------------------------------------------------------------------

    def lease(
        self, stages: tuple[str, ...], worker: str, ttl_ns: int, now_ns: int
    ) -> TaskRow | None:
        """Hand a ready task of one of ``stages`` to ``worker``, or None: of the job with the
        least estimated work, its oldest task; but jobs waiting longer than `AGED_NS` first,
        oldest first. So a small job is not queued behind large ones that came before it, and
        a stream of small jobs delays a large one by `AGED_NS` at most."""
        if not stages:
            return None
        marks = ",".join("?" * len(stages))
        with self._lock, self._engine.transaction() as db:
            row = db.execute(
                "SELECT t.* FROM tasks t JOIN jobs j ON j.id = t.job_id"
                f" WHERE t.state = 'pending' AND t.stage IN ({marks}) AND t.not_before_ns <= ?"
                " ORDER BY CASE WHEN j.created_ns < ? THEN 0 ELSE 1 END, j.work, t.seq"
                f" LIMIT 1{self._engine.skip_locked}",
                (*stages, now_ns, now_ns - AGED_NS),
            ).fetchone()
            if row is None:
                return None
            lease_id = uuid.uuid4().hex
            db.execute(
                "UPDATE tasks SET state = 'leased', lease_id = ?, lease_expires_ns = ?,"
                " worker = ?, attempts = attempts + 1 WHERE id = ?",
                (lease_id, now_ns + ttl_ns, worker, row["id"]),
            )
            return _row(db.execute("SELECT * FROM tasks WHERE id = ?", (row["id"],)).fetchone())

    def heartbeat(
        self, lease_ids: tuple[str, ...], worker: str, ttl_ns: int, now_ns: int
    ) -> set[str]:
        """Extend the live leases named that ``worker`` holds; returns those extended."""
        if not lease_ids:
            return set()
        marks = ",".join("?" * len(lease_ids))
        with self._lock, self._engine.transaction() as db:
            cur = db.execute(
                f"UPDATE tasks SET lease_expires_ns = ? WHERE state = 'leased'"
                f" AND lease_expires_ns > ? AND worker = ? AND lease_id IN ({marks})"
                " RETURNING lease_id",
                (now_ns + ttl_ns, now_ns, worker, *lease_ids),
            )
            return {row["lease_id"] for row in cur.fetchall()}

    def _held(
        self, db: Db, lease_id: str, task_id: str, now_ns: int, holder: str | None
    ) -> tuple[Any, str]:
        """The task if ``lease_id`` still holds it (for an identity's workers, when a
        ``holder`` identity is given), else None and why not; its job and it locked."""
        row = self._locked_task(db, task_id)
        if row is None:
            return None, f"no task {task_id!r}"
        if row["state"] == "cancelled":
            return None, f"task {task_id} was cancelled with its job"
        if row["state"] != "leased" or row["lease_id"] != lease_id:
            return (
                None,
                f"lease {lease_id[:8]} no longer holds task {task_id} (it expired and "
                f"the task was handed on, or it is already {row['state']})",
            )
        if row["lease_expires_ns"] <= now_ns:
            return None, f"lease {lease_id[:8]} on task {task_id} expired"
        if holder is not None and not str(row["worker"]).startswith(f"{holder}/"):
            return None, f"lease {lease_id[:8]} on task {task_id} is not held by {holder}"
        return row, ""

    def complete(
        self,
        lease_id: str,
        task_id: str,
        outputs: dict[str, str],
        facts: dict[str, Any],
        now_ns: int,
        holder: str | None = None,
    ) -> Outcome:
        """Record a task's result if its lease still holds (by ``holder``'s workers, when
        given), and advance the job's DAG."""
        with self._lock, self._engine.transaction() as db:
            row, why = self._held(db, lease_id, task_id, now_ns, holder)
            if row is None:
                return Outcome(False, why)
            missing = [
                sha
                for sha in outputs.values()
                if db.execute("SELECT 1 FROM blobs WHERE sha = ?", (sha,)).fetchone() is None
            ]
            if missing:
                return Outcome(False, f"output blobs not stored: {missing}; put them first")
            db.execute(
                "UPDATE tasks SET state = 'done', lease_id = NULL, outputs = ?, facts = ?"
                " WHERE id = ?",
                (json.dumps(outputs), json.dumps(facts), task_id),
            )
            events = [self._task_event(db, row, "completed")]
            new = self._advance(db, row, outputs, facts, now_ns, events)
            return Outcome(True, events=tuple(events), new_tasks=new)

    def fail(
        self,
        lease_id: str,
        task_id: str,
        error: str,
        retryable: bool,
        now_ns: int,
        holder: str | None = None,
    ) -> Outcome:
        """Record a failed attempt: retry later, dead-letter, or fail the job (non-retryable)."""
        with self._lock, self._engine.transaction() as db:
            row, why = self._held(db, lease_id, task_id, now_ns, holder)
            if row is None:
                return Outcome(False, why)
            events: list[dict[str, Any]] = []
            if retryable:
                self._retry_or_bury(db, row, error, now_ns, events)
            else:
                db.execute(
                    "UPDATE tasks SET state = 'failed', lease_id = NULL, error = ? WHERE id = ?",
                    (error, task_id),
                )
                events.append(self._task_event(db, row, "failed", error))
                self._fail_job(db, row["job_id"], error, now_ns, events)
            return Outcome(True, events=tuple(events))

    def expire(self, now_ns: int) -> Outcome:
        """Take back every lease past its expiry: requeue with backoff, or dead-letter."""
        with self._lock, self._engine.transaction() as db:
            expired = "state = 'leased' AND lease_expires_ns <= ?"
            rows = self._lock_each(db, expired, (now_ns,))
            events: list[dict[str, Any]] = []
            for row in rows:
                self._retry_or_bury(
                    db, row, f"lease expired (worker {row['worker']} silent)", now_ns, events
                )
            return Outcome(True, events=tuple(events), new_tasks=len(rows))

    def release_worker(self, worker: str, now_ns: int) -> Outcome:
        """Take back every lease of a worker known to be gone: requeue now, or dead-letter."""
        with self._lock, self._engine.transaction() as db:
            rows = self._lock_each(db, "state = 'leased' AND worker = ?", (worker,))
            events: list[dict[str, Any]] = []
            for row in rows:
                self._retry_or_bury(
                    db,
                    row,
                    f"worker {worker} gone (liveliness lost)",
                    now_ns,
                    events,
                    backoff=False,
                )
            return Outcome(True, events=tuple(events), new_tasks=len(rows))

    def next_ready_ns(self) -> int | None:
        """When the next backed-off task becomes ready, if any is waiting."""
        with self._lock:
            row = self._read(
                "SELECT MIN(not_before_ns) AS t FROM tasks WHERE state = 'pending'"
            ).fetchone()
        return row["t"] if row and row["t"] is not None else None

    # -- dead letters ------------------------------------------------------------------------

    def dead_letters(self) -> list[TaskRow]:
        with self._lock:
            rows = self._read("SELECT * FROM tasks WHERE state = 'dead' ORDER BY seq")
            return [_row(r) for r in rows.fetchall()]

    def redrive(self, task_id: str, now_ns: int) -> Outcome:
        """Give a dead task a fresh set of attempts and put its job back to running."""
        with self._lock, self._engine.transaction() as db:
            row = self._locked_task(db, task_id)
            if row is None or row["state"] != "dead":
                return Outcome(False, f"task {task_id!r} is not in the dead letters")
            failed = db.execute(
                "SELECT id FROM tasks WHERE job_id = ? AND state = 'failed'", (row["job_id"],)
            ).fetchone()
            if failed is not None:
                return Outcome(
                    False,
                    f"job {row['job_id']} failed for good at {failed['id']} "
                    f"(not retryable): redriving {task_id} cannot finish it",
                )
            db.execute(
                "UPDATE tasks SET state = 'pending', attempts = 0, not_before_ns = 0,"
                " error = NULL WHERE id = ?",
                (task_id,),
            )
            # the siblings the failure cancelled run again too, or the job's join never comes
            db.execute(
                "UPDATE tasks SET state = 'pending', not_before_ns = 0 WHERE job_id = ?"
                " AND state = 'cancelled'",
                (row["job_id"],),
            )
            db.execute(
                "UPDATE jobs SET state = 'running', error = NULL, updated_ns = ? WHERE id = ?",
                (now_ns, row["job_id"]),
            )
            return Outcome(True, events=(self._task_event(db, row, "redriven"),), new_tasks=1)

    # -- internals ---------------------------------------------------------------------------

    def _lock_job(self, db: Db, job_id: str) -> Any:
        """The job's state, its row locked for this transaction (None: no such job)."""
        return db.execute(
            f"SELECT state FROM jobs WHERE id = ?{self._for_update}", (job_id,)
        ).fetchone()

    def _locked_task(
        self, db: Db, task_id: str, where: str = "", params: tuple[Any, ...] = ()
    ) -> Any:
        """The task (if it still matches ``where``): its job locked first, then it."""
        found = db.execute("SELECT job_id FROM tasks WHERE id = ?", (task_id,)).fetchone()
        if found is None:
            return None
        self._lock_job(db, found["job_id"])
        return db.execute(
            f"SELECT * FROM tasks WHERE id = ?{where}{self._for_update}", (task_id, *params)
        ).fetchone()

    def _lock_each(self, db: Db, where: str, params: tuple[Any, ...]) -> list[Any]:
        """The tasks matching ``where``, each locked with its job (jobs in id order, so two
        dispatchers never wait on each other in a circle); one that another transaction
        changed meanwhile so that it no longer matches is left out."""
        ids = db.execute(
            f"SELECT id FROM tasks WHERE {where} ORDER BY job_id, seq", params
        ).fetchall()
        rows = [self._locked_task(db, r["id"], f" AND {where}", params) for r in ids]
        return [row for row in rows if row is not None]

    def _insert_task(
        self, db: Db, job_id: str, stage: str, shard: int, inputs: dict[str, str]
    ) -> None:
        seq = db.execute(self._engine.next_seq).fetchone()["n"]
        db.execute(
            "INSERT INTO tasks (id, seq, job_id, stage, shard, state, inputs)"
            " VALUES (?, ?, ?, ?, ?, 'pending', ?) ON CONFLICT DO NOTHING",
            (f"{job_id}:{stage}:{shard}", seq, job_id, stage, shard, json.dumps(inputs)),
        )

    def _advance(
        self,
        db: Db,
        row: Any,
        outputs: dict[str, str],
        facts: dict[str, Any],
        now_ns: int,
        events: list[dict[str, Any]],
    ) -> int:
        """Create the tasks that the finished one unlocks, or finish the job."""
        job_id = row["job_id"]
        done = {
            (r["stage"], r["shard"]): dag.Done(json.loads(r["outputs"]), json.loads(r["facts"]))
            for r in db.execute(
                "SELECT stage, shard, outputs, facts FROM tasks WHERE job_id = ?"
                " AND state = 'done'",
                (job_id,),
            ).fetchall()
        }
        inputs = json.loads(row["inputs"])
        step = dag.after(row["stage"], row["shard"], inputs, outputs, facts, done)
        for stage, shard, task_inputs in step.tasks:
            self._insert_task(db, job_id, stage, shard, task_inputs)
        if step.result_sha is not None:
            db.execute(
                "UPDATE jobs SET state = 'done', result_sha = ?, updated_ns = ?"
                " WHERE id = ? AND state = 'running'",
                (step.result_sha, now_ns, job_id),
            )
            events.append({"job_id": job_id, "kind": "job_done"})
        return len(step.tasks)

    def _retry_or_bury(
        self,
        db: Db,
        row: Any,
        error: str,
        now_ns: int,
        events: list[dict[str, Any]],
        *,
        backoff: bool = True,
    ) -> None:
        job_state = db.execute("SELECT state FROM jobs WHERE id = ?", (row["job_id"],)).fetchone()
        if job_state is not None and job_state["state"] != "running":
            # its job already ended (failed or cancelled): never run it again
            db.execute(
                "UPDATE tasks SET state = 'cancelled', lease_id = NULL WHERE id = ?", (row["id"],)
            )
            return
        if row["attempts"] >= self.policy.max_attempts:
            db.execute(
                "UPDATE tasks SET state = 'dead', lease_id = NULL, error = ? WHERE id = ?",
                (error, row["id"]),
            )
            events.append(self._task_event(db, row, "dead", error))
            self._fail_job(
                db,
                row["job_id"],
                f"task {row['id']} failed {row['attempts']} times: {error}",
                now_ns,
                events,
            )
            return
        delay_ns = int(self.policy.backoff_s(row["attempts"], self._rng) * 1e9) if backoff else 0
        db.execute(
            "UPDATE tasks SET state = 'pending', lease_id = NULL, error = ?,"
            " not_before_ns = ? WHERE id = ?",
            (error, now_ns + delay_ns, row["id"]),
        )
        events.append(self._task_event(db, row, "requeued", error))

    def _fail_job(
        self,
        db: Db,
        job_id: str,
        error: str,
        now_ns: int,
        events: list[dict[str, Any]],
    ) -> None:
        cur = db.execute(
            "UPDATE jobs SET state = 'failed', error = ?, updated_ns = ?"
            " WHERE id = ? AND state = 'running'",
            (error, now_ns, job_id),
        )
        if cur.rowcount:
            db.execute(
                "UPDATE tasks SET state = 'cancelled' WHERE job_id = ? AND state = 'pending'",
                (job_id,),
            )
            events.append({"job_id": job_id, "kind": "job_failed", "detail": error})

    def _task_event(self, db: Db, row: Any, kind: str, detail: str | None = None) -> dict[str, Any]:
        counts = db.execute(
            "SELECT COUNT(*) AS total, SUM(CASE WHEN state = 'done' THEN 1 ELSE 0 END) AS done"
            " FROM tasks"
            " WHERE job_id = ? AND stage = ?",
            (row["job_id"], row["stage"]),
        ).fetchone()
        return {
            "job_id": row["job_id"],
            "kind": kind,
            "stage": row["stage"],
            "shard": row["shard"],
            "worker_id": row["worker"],
            "detail": detail,
            "done": counts["done"] or 0,
            "total": counts["total"],
        }


def _row(r: Any) -> TaskRow:
    return TaskRow(
        r["id"],
        r["job_id"],
        r["stage"],
        r["shard"],
        r["state"],
        r["attempts"],
        r["lease_id"],
        r["lease_expires_ns"],
        r["worker"],
        json.loads(r["inputs"]),
        r["error"],
    )
